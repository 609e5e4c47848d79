// load_network on any bytes (checksums repaired, checksums.h): which network a file
// rebuilds comes from its metadata, so this reaches the metadata limits
// (nn/models/network_file.cpp) and apply_weights. A FormatError naming the file or a
// loaded network; anything else is a bug.
#include <cstdlib>

#include "checksums.h"
#include "fuzz_util.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace cullnet;
  const std::string path = fuzz::write_repaired(data, size, "network.cnt");
  try {
    nn::models::LoadedNetwork net = nn::models::load_network(path);
    if (!net.kpn == !net.cullnet) std::abort();  // exactly one of the two
  } catch (const nn::FormatError& e) {
    fuzz::expect_named(e, path);
  }
  return 0;
}
