#include "nn/models/cullnet_resnet.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <cmath>
#include <cstdlib>
#include <random>
#include <stdexcept>
#include <string>

#include "nn/layers/parallel.h"
#include "nn/models/init.h"
#include "nn/models/network_file.h"
#include "nn/reference/merge_ref.h"
#include "nn/switches.h"

namespace cullnet::nn::models {

int64_t CullNetConfig::planes(int64_t base) const {
  return std::max<int64_t>(1, std::llround(static_cast<double>(base) * width));
}

int64_t CullNetConfig::groups(int64_t channels) const {
  int64_t g = std::max<int64_t>(
      1, std::llround(static_cast<double>(channels) / static_cast<double>(channels_per_group)));
  g = std::min(g, channels);
  while (channels % g != 0) --g;
  return g;
}

void CullNetConfig::validate() const {
  if (input_size < 32)
    throw std::invalid_argument("CullNet input_size must be >= 32, got " +
                                std::to_string(input_size));
  if (in_channels < 1)
    throw std::invalid_argument("CullNet in_channels must be >= 1, got " +
                                std::to_string(in_channels));
  if (!(width > 0) || !std::isfinite(width))
    throw std::invalid_argument("CullNet width must be a positive number, got " +
                                std::to_string(width));
  if (channels_per_group < 1)
    throw std::invalid_argument("CullNet channels_per_group must be >= 1, got " +
                                std::to_string(channels_per_group));
}

namespace {

Conv2dOptions conv_options(int64_t in, int64_t out, int64_t k, int64_t s, int64_t p) {
  Conv2dOptions o;
  o.in_channels = in;
  o.out_channels = out;
  o.kernel = k;
  o.stride = s;
  o.padding = p;
  o.bias = false;  // every ResNet conv is followed by a norm
  return o;
}

void init_gn(GroupNorm& gn) {
  gn.weight.value.fill(1.0f);
  gn.bias.value.zero();
}

// out = a + b: the bottleneck's dL/dx from its main path and its shortcut.
void add_into(const Tensor& a, const Tensor& b, Tensor& out, bool use_reference) {
  if (a.shape() != b.shape()) require_same_shape(a, b, "Bottleneck gradient sum");
  out.resize(a.shape());
  if (use_reference) {
    reference::add_forward(a.data(), b.data(), a.numel(), out.data());
    return;
  }
  detail::parallel_ranges(a.numel(), [&](int64_t begin, int64_t end) {
    using ConstMap = Eigen::Map<const Eigen::ArrayXf>;
    Eigen::Map<Eigen::ArrayXf>(out.data() + begin, end - begin) =
        ConstMap(a.data() + begin, end - begin) + ConstMap(b.data() + begin, end - begin);
  });
}

}  // namespace

// ---------------------------------------------------------------------------------------
// Bottleneck

Bottleneck::Bottleneck(int64_t in_channels, int64_t planes, int64_t stride,
                       const CullNetConfig& config)
    : conv1_(conv_options(in_channels, planes, 1, 1, 0)),
      conv2_(conv_options(planes, planes, 3, stride, 1)),
      conv3_(conv_options(planes, 4 * planes, 1, 1, 0)),
      gn1_(config.groups(planes), planes),
      gn2_(config.groups(planes), planes),
      gn3_(config.groups(4 * planes), 4 * planes) {
  if (stride != 1 || in_channels != 4 * planes) {
    down_conv_ = std::make_unique<Conv2d>(conv_options(in_channels, 4 * planes, 1, stride, 0));
    down_gn_ = std::make_unique<GroupNorm>(config.groups(4 * planes), 4 * planes);
  }
}

const Tensor& Bottleneck::forward(const Tensor& x) {
  if (fused_) {
    const Tensor& h1 = gn1_.forward(conv1_.forward(x));  // ReLU in gn1's epilogue
    const Tensor& h2 = gn2_.forward(conv2_.forward(h1));
    const Tensor& shortcut = down_conv_ ? down_gn_->forward(down_conv_->forward(x)) : x;
    return gn3_.forward(conv3_.forward(h2), shortcut);  // ReLU(gn3(.) + shortcut)
  }
  const Tensor& h1 = relu1_.forward(gn1_.forward(conv1_.forward(x)));
  const Tensor& h2 = relu2_.forward(gn2_.forward(conv2_.forward(h1)));
  const Tensor& h3 = gn3_.forward(conv3_.forward(h2));
  const Tensor& shortcut = down_conv_ ? down_gn_->forward(down_conv_->forward(x)) : x;
  return relu3_.forward(add_.forward(h3, shortcut));
}

const Tensor& Bottleneck::backward(const Tensor& dy) {
  if (fused_) {
    const Tensor& d3 = gn3_.backward(dy);
    const Tensor& ds = gn3_.residual_grad();  // dy masked by the block's ReLU
    const Tensor& d_main =
        conv1_.backward(gn1_.backward(conv2_.backward(gn2_.backward(conv3_.backward(d3)))));
    const Tensor& d_short = down_conv_ ? down_conv_->backward(down_gn_->backward(ds)) : ds;
    add_into(d_main, d_short, dx_, use_reference_);
    return dx_;
  }
  const Tensor& ds = add_.backward(relu3_.backward(dy));  // dL/d(h3) == dL/d(shortcut)
  const Tensor& d_main = conv1_.backward(gn1_.backward(relu1_.backward(
      conv2_.backward(gn2_.backward(relu2_.backward(conv3_.backward(gn3_.backward(ds))))))));
  const Tensor& d_short = down_conv_ ? down_conv_->backward(down_gn_->backward(ds)) : ds;
  add_into(d_main, d_short, dx_, use_reference_);
  return dx_;
}

void Bottleneck::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  conv1_.collect(prefix + "conv1.", out);
  gn1_.collect(prefix + "gn1.", out);
  conv2_.collect(prefix + "conv2.", out);
  gn2_.collect(prefix + "gn2.", out);
  conv3_.collect(prefix + "conv3.", out);
  gn3_.collect(prefix + "gn3.", out);
  if (down_conv_) {
    down_conv_->collect(prefix + "downsample.0.", out);
    down_gn_->collect(prefix + "downsample.1.", out);
  }
}

void Bottleneck::set_training(bool training) {
  Layer::set_training(training);
  for (Layer* l : std::initializer_list<Layer*>{&conv1_, &conv2_, &conv3_, &gn1_, &gn2_, &gn3_,
                                                &relu1_, &relu2_, &relu3_})
    l->set_training(training);
  if (down_conv_) {
    down_conv_->set_training(training);
    down_gn_->set_training(training);
  }
}

void Bottleneck::set_use_reference(bool on) {
  const ConvAlgorithm a = on ? ConvAlgorithm::Reference : ConvAlgorithm::Default;
  for (Conv2d* c : {&conv1_, &conv2_, &conv3_}) c->set_algorithm(a);
  for (GroupNorm* g : {&gn1_, &gn2_, &gn3_}) g->set_use_reference(on);
  for (ReLU* r : {&relu1_, &relu2_, &relu3_}) r->set_use_reference(on);
  add_.set_use_reference(on);
  use_reference_ = on;
  if (down_conv_) {
    down_conv_->set_algorithm(a);
    down_gn_->set_use_reference(on);
  }
}

void Bottleneck::set_fused_norm(bool on) {
  fused_ = on;
  for (GroupNorm* g : {&gn1_, &gn2_, &gn3_}) g->set_relu(on);
}

void Bottleneck::init(std::mt19937_64& rng) {
  for (Conv2d* c : {&conv1_, &conv2_, &conv3_}) kaiming_normal(c->weight.value, Fan::Out, 0, rng);
  for (GroupNorm* g : {&gn1_, &gn2_, &gn3_}) init_gn(*g);
  // The last norm's gamma starts at 0 (the CullNet authors' code, after Goyal et al.'s
  // "zero gamma"): every residual branch then starts as the identity, so the deep
  // network begins as a shallow one and trains stably at the paper's lr 0.01 (Sec. 3.3).
  gn3_.weight.value.zero();
  if (down_conv_) {
    kaiming_normal(down_conv_->weight.value, Fan::Out, 0, rng);
    init_gn(*down_gn_);
  }
}

double Bottleneck::flops(const Shape& input, Shape& output) const {
  const Shape s1 = conv1_.output_shape(input);
  const Shape s2 = conv2_.output_shape(s1);
  output = conv3_.output_shape(s2);
  double f = conv1_.flops(input) + conv2_.flops(s1) + conv3_.flops(s2);
  if (down_conv_) f += down_conv_->flops(input);
  return f;
}

// ---------------------------------------------------------------------------------------
// CullNetResNet

CullNetResNet::CullNetResNet(const CullNetConfig& config)
    : config_((config.validate(), config)),
      conv1_(conv_options(config.in_channels, config.planes(64), 7, 2, 3)),
      gn1_(config.groups(config.planes(64)), config.planes(64)),
      maxpool_(3, 2, 1),
      fc_(4 * config.planes(512), 1) {
  const std::array<int64_t, 4> planes = {64, 128, 256, 512};
  const std::array<int, 4> blocks = {3, 4, 6, 3};
  int64_t in = config_.planes(64);
  layers_.resize(4);
  for (int l = 0; l < 4; ++l) {
    const int64_t p = config_.planes(planes[l]);
    for (int b = 0; b < blocks[l]; ++b) {
      const int64_t stride = (b == 0 && l > 0) ? 2 : 1;
      layers_[l].push_back(std::make_unique<Bottleneck>(in, p, stride, config_));
      in = 4 * p;
    }
  }
  init(0);
  set_fused_norm(fused_norm_default());
}

void CullNetResNet::set_fused_norm(bool on) {
  fused_norm_ = on;
  logits_ = nullptr;
  gn1_.set_relu(on);
  for (auto& layer : layers_)
    for (auto& block : layer) block->set_fused_norm(on);
}

void CullNetResNet::init(uint64_t seed) {
  std::mt19937_64 rng(seed);
  kaiming_normal(conv1_.weight.value, Fan::Out, 0, rng);
  init_gn(gn1_);
  for (auto& layer : layers_)
    for (auto& block : layer) block->init(rng);
  const double bound = 1.0 / std::sqrt(static_cast<double>(fc_.weight.value.dim(1)));
  uniform(fc_.weight.value, bound, rng);
  uniform(fc_.bias.value, bound, rng);
}

const Tensor& CullNetResNet::forward(const Tensor& x) {
  if (x.rank() != 4 || x.c() != config_.in_channels || x.h() < 32 || x.w() < 32)
    throw ShapeError("CullNetResNet: input (N, " + std::to_string(config_.in_channels) +
                     ", H, W) with H, W >= 32 expected, got " + x.shape().str());
  const Tensor& stem = gn1_.forward(conv1_.forward(x));  // fused: ReLU(gn1(.))
  const Tensor* h = &maxpool_.forward(fused_norm_ ? stem : relu_.forward(stem));
  for (auto& layer : layers_)
    for (auto& block : layer) h = &block->forward(*h);
  logits_ = &fc_.forward(avgpool_.forward(*h));
  return sigmoid_.forward(*logits_);
}

const Tensor& CullNetResNet::backward(const Tensor& dy) {
  return backward_logits(sigmoid_.backward(dy));
}

const Tensor& CullNetResNet::backward_logits(const Tensor& dlogit) {
  if (!training_) throw std::logic_error("CullNetResNet::backward in inference mode");
  if (!logits_) throw std::logic_error("CullNetResNet::backward before forward");
  require_shape(dlogit, logits_->shape(), "CullNetResNet::backward dL/dlogit");
  const Tensor* d = &avgpool_.backward(fc_.backward(dlogit));  // fc: dx shaped as x
  for (auto l = layers_.rbegin(); l != layers_.rend(); ++l)
    for (auto b = l->rbegin(); b != l->rend(); ++b) d = &(*b)->backward(*d);
  const Tensor& d_stem = maxpool_.backward(*d);
  return conv1_.backward(gn1_.backward(fused_norm_ ? d_stem : relu_.backward(d_stem)));
}

std::vector<NamedTensor> CullNetResNet::collect() {
  std::vector<NamedTensor> out;
  conv1_.collect("conv1.", out);
  gn1_.collect("gn1.", out);
  for (size_t l = 0; l < layers_.size(); ++l)
    for (size_t b = 0; b < layers_[l].size(); ++b)
      layers_[l][b]->collect("layer" + std::to_string(l + 1) + "." + std::to_string(b) + ".", out);
  fc_.collect("fc.", out);
  return out;
}

void CullNetResNet::set_training(bool training) {
  training_ = training;
  for (Layer* l :
       std::initializer_list<Layer*>{&conv1_, &gn1_, &relu_, &maxpool_, &avgpool_, &fc_, &sigmoid_})
    l->set_training(training);
  for (auto& layer : layers_)
    for (auto& block : layer) block->set_training(training);
}

void CullNetResNet::set_use_reference(bool on) {
  conv1_.set_algorithm(on ? ConvAlgorithm::Reference : ConvAlgorithm::Default);
  gn1_.set_use_reference(on);
  relu_.set_use_reference(on);
  maxpool_.set_use_reference(on);
  avgpool_.set_use_reference(on);
  fc_.set_use_reference(on);
  sigmoid_.set_use_reference(on);
  for (auto& layer : layers_)
    for (auto& block : layer) block->set_use_reference(on);
}

double CullNetResNet::flops(int64_t batch) const {
  const int64_t s = config_.input_size;
  const Shape in{batch, config_.in_channels, s, s};
  double total = conv1_.flops(in);
  Shape h = maxpool_.output_shape(conv1_.output_shape(in));
  for (const auto& layer : layers_)
    for (const auto& block : layer) {
      Shape out;
      total += block->flops(h, out);
      h = out;
    }
  total += 2.0 * static_cast<double>(batch) * static_cast<double>(fc_.weight.value.numel());
  return total;
}

int64_t CullNetResNet::parameter_count() {
  int64_t n = 0;
  for (const NamedTensor& t : collect())
    if (t.param) n += t.value->numel();
  return n;
}

std::map<std::string, std::string> CullNetResNet::metadata() const {
  return cullnet_metadata(config_);
}

}  // namespace cullnet::nn::models
