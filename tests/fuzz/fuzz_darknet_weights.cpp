// load_darknet_weights on any bytes, into a tiny KPN built once (the network, not the
// file, says how many floats each layer takes), reading every whole layer and then a
// prefix of two convs. A FormatError naming the file or a load; anything else is a bug.
#include <cstdlib>

#include "fuzz_util.h"
#include "nn/io/tensor_file.h"
#include "nn/models/darknet_weights.h"

namespace {

// tests/fuzz/make_fuzz_seeds.cpp writes its seeds for the same config.
cullnet::nn::models::KeypointProposalNet& network() {
  static cullnet::nn::models::KeypointProposalNet net([] {
    cullnet::nn::models::KpnConfig c;
    c.width = 0.015625;
    c.input_size = 32;
    c.keypoints = 1;
    c.classes = 0;
    return c;
  }());
  return net;
}

void load(const std::string& path, int max_convs) {
  try {
    const auto r = cullnet::nn::models::load_darknet_weights(path, network(), max_convs);
    if (r.convs_loaded < 0 || r.trailing_bytes < 0) std::abort();
  } catch (const cullnet::nn::FormatError& e) {
    cullnet::fuzz::expect_named(e, path);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path = cullnet::fuzz::scratch() + "/input.weights";
  cullnet::fuzz::write_file(path, data, size);
  load(path, -1);
  load(path, 2);
  return 0;
}
