#include "nn/layers/conv_bn_act.h"

#include <cmath>
#include <stdexcept>

#include "nn/switches.h"

namespace cullnet::nn {

namespace {

Conv2dOptions conv_options(const ConvBnActOptions& o, bool bias) {
  return {o.in_channels, o.out_channels, o.kernel, o.stride, o.padding, bias};
}

// A cheap position-weighted sample of a tensor (see Conv2d's stale-transform check).
double sample(const Tensor& t) {
  const int64_t step = std::max<int64_t>(1, t.numel() / 64);
  double s = 0;
  for (int64_t i = 0, j = 1; i < t.numel(); i += step, ++j) s += j * static_cast<double>(t[i]);
  return s;
}

}  // namespace

ConvBnAct::ConvBnAct(const ConvBnActOptions& o)
    : conv(conv_options(o, false)),
      bn(o.out_channels),
      act(o.slope),
      options_(o),
      folded_(conv_options(o, true)) {
  if (o.leaky_relu) folded_.set_fused_leaky_relu(o.slope);
  folded_.set_training(false);
  set_fused_norm(fused_norm_default());
}

void ConvBnAct::set_fused_norm(bool on) {
  fused_norm_ = on;
  if (on && options_.leaky_relu)
    bn.set_fused_leaky_relu(options_.slope);
  else
    bn.clear_fused_activation();
}

double ConvBnAct::fingerprint() const {
  return sample(conv.weight.value) + 3 * sample(bn.weight.value) + 5 * sample(bn.bias.value) +
         7 * sample(bn.running_mean) + 11 * sample(bn.running_var);
}

void ConvBnAct::prepare_inference() {
  const int64_t Cout = options_.out_channels;
  const int64_t per_channel = conv.weight.value.numel() / Cout;
  for (int64_t co = 0; co < Cout; ++co) {
    const double scale =
        bn.weight.value[co] / std::sqrt(static_cast<double>(bn.running_var[co]) + bn.eps());
    for (int64_t i = 0; i < per_channel; ++i)
      folded_.weight.value[co * per_channel + i] =
          static_cast<float>(conv.weight.value[co * per_channel + i] * scale);
    folded_.bias.value[co] = static_cast<float>(bn.bias.value[co] - bn.running_mean[co] * scale);
  }
  folded_.invalidate_weights();
  folded_valid_ = true;
  folded_fingerprint_ = fingerprint();
}

void ConvBnAct::set_training(bool training) {
  Layer::set_training(training);
  conv.set_training(training);
  bn.set_training(training);
  act.set_training(training);
  if (!training) prepare_inference();
}

void ConvBnAct::set_algorithm(ConvAlgorithm a) {
  conv.set_algorithm(a);
  folded_.set_algorithm(a);
}

const Tensor& ConvBnAct::forward(const Tensor& x) {
  if (!training_) {
    if (!folded_valid_ || fingerprint() != folded_fingerprint_)
      throw std::logic_error(
          "ConvBnAct::forward: parameters changed in inference mode without "
          "prepare_inference()");
    return folded_.forward(x);
  }
  const Tensor& z = bn.forward(conv.forward(x));
  return options_.leaky_relu && !fused_norm_ ? act.forward(z) : z;
}

const Tensor& ConvBnAct::backward(const Tensor& dy) {
  if (!training_) throw std::logic_error("ConvBnAct::backward: block is in inference mode");
  const Tensor& dz = options_.leaky_relu && !fused_norm_ ? act.backward(dy) : dy;
  return conv.backward(bn.backward(dz));
}

void ConvBnAct::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  conv.collect(prefix + "conv.", out);
  bn.collect(prefix + "bn.", out);
}

}  // namespace cullnet::nn
