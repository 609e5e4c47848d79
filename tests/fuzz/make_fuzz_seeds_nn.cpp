// Writes the seed corpus of the tensor-file fuzz targets (tensor_file, network_file,
// darknet_weights) into <out>/<target>/, each seed a valid input made by the project's own
// writers (nothing downloaded, nothing of this machine):
//   make_fuzz_seeds_nn OUT
// make_fuzz_seeds.cpp writes the dataset targets' seeds; this one needs only cullnet_nn,
// so that the first targets can run before the other libraries are built.
#include <cstdio>
#include <sstream>

#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"
#include "seed_util.h"

namespace {

using namespace cullnet;
using namespace cullnet::fuzz;

nn::Tensor ramp(const nn::Shape& s) {
  nn::Tensor t(s);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = 0.25f * static_cast<float>(i) - 1.f;
  return t;
}

void tensor_files() {
  nn::TensorFile empty;
  nn::save_tensor_file(scratch("empty.cnt"), empty);
  seed("tensor_file", "empty", read_all(scratch("empty.cnt")));
  nn::TensorFile f;
  f.metadata = {{"arch", "none"}, {"note", "seed"}, {"width", "0.5"}};
  f.tensors = {{"a", ramp(nn::Shape{3})},
               {"b.weight", ramp(nn::Shape{2, 3})},
               {"c/0", ramp(nn::Shape{1, 2, 2})},
               {"optim/sgd/momentum/d", ramp(nn::Shape{2, 1, 3, 3})},
               {"zero", nn::Tensor(nn::Shape{0, 4})}};
  nn::save_tensor_file(scratch("ranks.cnt"), f);
  seed("tensor_file", "ranks", read_all(scratch("ranks.cnt")));
}

nn::models::KpnConfig tiny_kpn() {  // also fuzz_darknet_weights.cpp's network
  nn::models::KpnConfig c;
  c.width = 0.015625;
  c.input_size = 32;
  c.keypoints = 1;
  c.classes = 0;
  return c;
}

void network_files() {
  nn::models::KeypointProposalNet kpn(tiny_kpn());
  kpn.init(1);
  nn::models::save_network(scratch("kpn.cnt"), kpn);
  seed("network_file", "kpn", read_all(scratch("kpn.cnt")));
  nn::models::CullNetConfig cc;
  cc.width = 0.015625;
  cc.input_size = 32;
  cc.in_channels = 4;
  nn::models::CullNetResNet cull(cc);
  cull.init(2);
  nn::models::save_network(scratch("cullnet.cnt"), cull);
  seed("network_file", "cullnet", read_all(scratch("cullnet.cnt")));
}

// Darknet's layout (nn/models/darknet_weights.h): header, then per conv in cfg order
// (BN: beta, gamma, mean, var | bias), kernel.
void darknet_weights() {
  nn::models::KeypointProposalNet net(tiny_kpn());
  net.init(3);
  for (int version : {1, 2}) {
    for (int convs : {1, 3, 75}) {
      std::ostringstream b;
      const int32_t header[3] = {0, version, 0};
      b.write(reinterpret_cast<const char*>(header), sizeof header);
      if (version == 2) {
        const int64_t seen = 64000;
        b.write(reinterpret_cast<const char*>(&seen), sizeof seen);
      } else {
        const int32_t seen = 64000;
        b.write(reinterpret_cast<const char*>(&seen), sizeof seen);
      }
      int n = 0;
      for (const auto& [index, cv] : net.convs()) {
        if (n++ == convs) break;
        std::vector<const nn::Tensor*> parts;
        if (nn::BatchNorm2d* bn = cv->bn())
          parts = {&bn->bias.value, &bn->weight.value, &bn->running_mean, &bn->running_var};
        else
          parts = {&cv->conv().bias.value};
        parts.push_back(&cv->conv().weight.value);
        for (const nn::Tensor* t : parts)
          b.write(reinterpret_cast<const char*>(t->data()),
                  static_cast<std::streamsize>(t->numel() * sizeof(float)));
      }
      seed("darknet_weights", "v0." + std::to_string(version) + "_" + std::to_string(convs),
           b.str());
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  return cullnet::fuzz::seed_main(argc, argv, [] {
    tensor_files();
    network_files();
    darknet_weights();
  });
}
