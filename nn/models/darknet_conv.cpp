#include "nn/models/darknet_conv.h"

#include "nn/models/init.h"

namespace cullnet::nn::models {

namespace {
Conv2dOptions conv_options(int64_t in, int64_t out, int64_t k, int64_t s, bool bn) {
  Conv2dOptions o;
  o.in_channels = in;
  o.out_channels = out;
  o.kernel = k;
  o.stride = s;
  o.padding = k / 2;
  o.bias = !bn;
  return o;
}
}  // namespace

DarknetConv::DarknetConv(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride,
                         bool batch_normalize)
    : conv_(conv_options(in_channels, out_channels, kernel, stride, batch_normalize)) {
  if (batch_normalize) {
    bn_ = std::make_unique<BatchNorm2d>(out_channels);
    act_ = std::make_unique<LeakyReLU>(0.1f);
  }
}

const Tensor& DarknetConv::forward(const Tensor& x) {
  const Tensor& z = conv_.forward(x);
  if (!bn_) return z;
  return act_->forward(bn_->forward(z));
}

const Tensor& DarknetConv::backward(const Tensor& dy) {
  if (!bn_) return conv_.backward(dy);
  return conv_.backward(bn_->backward(act_->backward(dy)));
}

void DarknetConv::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  conv_.collect(prefix + "conv.", out);
  if (bn_) bn_->collect(prefix + "bn.", out);
}

void DarknetConv::set_training(bool training) {
  Layer::set_training(training);
  conv_.set_training(training);
  if (bn_) {
    bn_->set_training(training);
    act_->set_training(training);
  }
}

void DarknetConv::set_use_reference(bool on) {
  conv_.set_algorithm(on ? ConvAlgorithm::Reference : ConvAlgorithm::Default);
  if (bn_) {
    bn_->set_use_reference(on);
    act_->set_use_reference(on);
  }
}

void DarknetConv::init(std::mt19937_64& rng) {
  kaiming_normal(conv_.weight.value, Fan::In, bn_ ? 0.1 : 1.0, rng);
  if (!bn_) {
    conv_.bias.value.zero();
    return;
  }
  bn_->weight.value.fill(1.0f);
  bn_->bias.value.zero();
  bn_->running_mean.zero();
  bn_->running_var.fill(1.0f);
}

}  // namespace cullnet::nn::models
