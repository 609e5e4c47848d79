#include "nn/models/darknet_conv.h"

#include "nn/models/init.h"

namespace cullnet::nn::models {

DarknetConv::DarknetConv(int64_t in_channels, int64_t out_channels, int64_t kernel, int64_t stride,
                         bool batch_normalize) {
  if (batch_normalize) {
    ConvBnActOptions o;
    o.in_channels = in_channels;
    o.out_channels = out_channels;
    o.kernel = kernel;
    o.stride = stride;
    o.padding = kernel / 2;
    o.leaky_relu = true;
    o.slope = 0.1f;
    block_ = std::make_unique<ConvBnAct>(o);
  } else {
    Conv2dOptions o;
    o.in_channels = in_channels;
    o.out_channels = out_channels;
    o.kernel = kernel;
    o.stride = stride;
    o.padding = kernel / 2;
    o.bias = true;
    linear_ = std::make_unique<Conv2d>(o);
  }
}

const Tensor& DarknetConv::forward(const Tensor& x) {
  return block_ ? block_->forward(x) : linear_->forward(x);
}

const Tensor& DarknetConv::backward(const Tensor& dy) {
  return block_ ? block_->backward(dy) : linear_->backward(dy);
}

void DarknetConv::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  if (block_)
    block_->collect(prefix, out);
  else
    linear_->collect(prefix + "conv.", out);
}

void DarknetConv::set_training(bool training) {
  Layer::set_training(training);
  if (block_)
    block_->set_training(training);  // inference: folds BatchNorm into the conv
  else
    linear_->set_training(training);
}

void DarknetConv::set_use_reference(bool on) {
  const ConvAlgorithm a = on ? ConvAlgorithm::Reference : ConvAlgorithm::Default;
  if (!block_) {
    linear_->set_algorithm(a);
    return;
  }
  block_->set_algorithm(a);
  block_->bn.set_use_reference(on);
  block_->act.set_use_reference(on);
}

void DarknetConv::weights_changed() {
  conv().invalidate_weights();
  if (block_ && !training()) block_->prepare_inference();
}

void DarknetConv::init(std::mt19937_64& rng) {
  kaiming_normal(conv().weight.value, Fan::In, block_ ? 0.1 : 1.0, rng);
  if (block_) {
    BatchNorm2d& bn = block_->bn;
    bn.weight.value.fill(1.0f);
    bn.bias.value.zero();
    bn.running_mean.zero();
    bn.running_var.fill(1.0f);
  } else {
    linear_->bias.value.zero();
  }
  weights_changed();
}

}  // namespace cullnet::nn::models
