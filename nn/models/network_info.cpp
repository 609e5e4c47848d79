#include "nn/models/network_info.h"

#include <cstdio>
#include <sstream>

namespace cullnet::nn::models {

namespace {

std::string with_thousands(int64_t v) {
  std::string s = std::to_string(v);
  for (int i = static_cast<int>(s.size()) - 3; i > 0; i -= 3) s.insert(i, ",");
  return s;
}

std::string flop_string(double flops) {
  char buf[32];
  if (flops >= 1e9)
    std::snprintf(buf, sizeof buf, "%.3f GFLOP", flops * 1e-9);
  else
    std::snprintf(buf, sizeof buf, "%.3f MFLOP", flops * 1e-6);
  return buf;
}

}  // namespace

std::string describe_network(LoadedNetwork& net) {
  std::ostringstream o;
  o << "architecture: " << net.arch() << "\n";
  if (net.kpn) {
    const KpnConfig& c = net.kpn->config();
    o << "  Darknet-53 backbone (52 convs, 23 residual blocks) + YOLOv3 three-scale head\n"
      << "  (yolov3.cfg layers 0..106, 75 convs), one anchor per cell, outputs of\n"
      << "  2n+1+c = " << c.output_channels() << " channels (n = " << c.keypoints
      << " keypoints x/y, confidence, c = " << c.classes << " classes)\n";
  } else {
    const CullNetConfig& c = net.cullnet->config();
    o << "  ResNet-50 (bottlenecks [3, 4, 6, 3]) with GroupNorm (" << c.channels_per_group
      << " channels per group),\n  " << c.in_channels
      << "-channel 7x7/2 stem, max pool 3/2, global average pool, fc to 1 output, sigmoid\n";
  }
  o << "hyper-parameters:\n";
  for (const auto& [k, v] : net.metadata) o << "  " << k << " = " << v << "\n";
  const int64_t params = net.kpn ? net.kpn->parameter_count() : net.cullnet->parameter_count();
  const double flops = net.kpn ? net.kpn->flops(1) : net.cullnet->flops(1);
  const Shape in = net.input_shape(1);
  o << "parameters: " << with_thousands(params) << "\n";
  o << "FLOPs (2 x MACs, conv + linear) at input " << in.str() << ": " << flop_string(flops)
    << "\n";
  o << "outputs:";
  if (net.kpn) {
    const KpnConfig& c = net.kpn->config();
    for (int64_t stride : {32, 16, 8})
      o << " " << Shape{1, c.output_channels(), in[2] / stride, in[3] / stride}.str();
    o << "\n";
  } else {
    o << " score (1, 1), logit (1, 1)\n";
  }
  return o.str();
}

}  // namespace cullnet::nn::models
