// CullNetResNet: the CullNet pose-scoring network (Gupta et al. 2019, Sec. 3.3):
// torchvision's ResNet-50 (bottleneck blocks [3, 4, 6, 3], stride on the 3x3 conv,
// downsample = 1x1 conv + norm) with GroupNorm in place of every BatchNorm, a 4-channel
// (RGB + rendered mask) 7x7 stride-2 stem, max pool 3/2/1, global average pool, a linear
// layer to one output and a sigmoid.
//   x: (N, C_in, S, S), default C_in = 4, S = 112  ->  score: (N, 1) in (0, 1).
//
// Tensor names are torchvision's resnet50 state-dict names with bn -> gn:
//   conv1.weight, gn1.weight, gn1.bias,
//   layer<L>.<B>.conv{1,2,3}.weight, layer<L>.<B>.gn{1,2,3}.{weight,bias},
//   layer<L>.<B>.downsample.0.weight, layer<L>.<B>.downsample.1.{weight,bias},
//   fc.weight, fc.bias
// so that a PyTorch state dict copies over without renaming.
//
// Width multiplier w: the bottleneck widths 64, 128, 256, 512 become
// planes = max(1, round(planes * w)) (the stem has planes(64) channels) and block outputs
// 4 * planes. GroupNorm grouping: channels_per_group (default 32, the paper's "32 group
// norm channels"); a layer with C channels gets G = C / cpg groups; where cpg does not
// divide C, or C < cpg (small widths), G is the largest divisor of C not above
// max(1, round(C / cpg)), so G always divides C.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "nn/layer.h"
#include "nn/layers/activation.h"
#include "nn/layers/conv2d.h"
#include "nn/layers/groupnorm.h"
#include "nn/layers/linear.h"
#include "nn/layers/merge.h"
#include "nn/layers/pooling.h"

namespace cullnet::nn::models {

struct CullNetConfig {
  int64_t input_size = 112;         // S
  int64_t in_channels = 4;          // RGB + mask
  double width = 1.0;               // 1.0 is ResNet-50
  int64_t channels_per_group = 32;  // GroupNorm

  int64_t planes(int64_t base) const;      // max(1, round(base * width))
  int64_t groups(int64_t channels) const;  // see the header comment
  // Throws std::invalid_argument naming the bad value.
  void validate() const;
};

// torchvision's Bottleneck with GroupNorm:
//   y = ReLU(gn3(conv3(ReLU(gn2(conv2(ReLU(gn1(conv1(x))))))) + shortcut(x)),
//   shortcut = downsample (1x1 stride-s conv + gn) or identity.
// Fused (default, see CullNetResNet::set_fused_norm): gn1 and gn2 apply their ReLU, gn3
// adds the shortcut and applies ReLU, each in its own output pass (GroupNorm's epilogue);
// unfused: separate GroupNorm, ReLU and Add layers. Same parameters either way.
class Bottleneck : public Layer {
 public:
  Bottleneck(int64_t in_channels, int64_t planes, int64_t stride, const CullNetConfig& config);

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;
  void set_training(bool training) override;
  void set_use_reference(bool on);  // see CullNetResNet::set_use_reference
  void set_fused_norm(bool on);     // see CullNetResNet::set_fused_norm
  void init(std::mt19937_64& rng);
  double flops(const Shape& input, Shape& output) const;

 private:
  Conv2d conv1_, conv2_, conv3_;
  GroupNorm gn1_, gn2_, gn3_;
  ReLU relu1_, relu2_, relu3_;
  std::unique_ptr<Conv2d> down_conv_;
  std::unique_ptr<GroupNorm> down_gn_;
  Add add_;
  bool fused_ = false;
  bool use_reference_ = false;
  Tensor dx_;
};

class CullNetResNet {
 public:
  explicit CullNetResNet(const CullNetConfig& config);
  CullNetResNet(const CullNetResNet&) = delete;
  CullNetResNet& operator=(const CullNetResNet&) = delete;

  // x: (N, C_in, S', S') with S' >= 32 (S' = input_size by default). Returns the scores
  // (N, 1), sigmoid(logit); owned by the network, overwritten by the next forward.
  const Tensor& forward(const Tensor& x);
  // The pre-sigmoid logits (N, 1) of the last forward (for a numerically stable loss).
  const Tensor& logits() const { return *logits_; }
  // dy: dL/dscore (N, 1). Adds dL/dtheta to every parameter's grad, returns dL/dx, or an
  // empty tensor after set_input_gradient(false).
  const Tensor& backward(const Tensor& dy);
  // As backward, but dy is dL/dlogit (N, 1) (skips the sigmoid).
  const Tensor& backward_logits(const Tensor& dlogit);
  // Whether backward computes dL/dx (default true); training needs only the parameter
  // gradients, and without dL/dx the stem conv skips its backward-data pass.
  void set_input_gradient(bool on) { conv1_.set_input_gradient(on); }

  std::vector<NamedTensor> collect();
  void set_training(bool training);
  bool training() const { return training_; }
  // true: every layer runs its plain reference loops (conv: ConvAlgorithm::Reference);
  // false (default): the fast kernels.
  void set_use_reference(bool on);
  // true: every GroupNorm that a ReLU (and in a bottleneck's last norm, the shortcut add)
  // follows applies them in its own output pass and backward (GroupNorm's fused epilogue);
  // false: separate GroupNorm, ReLU and Add layers. Same results up to rounding, same
  // tensor names. Default: fused_norm_default() (the switch CULLNET_FUSED_NORM,
  // nn/switches.h). A switch discards the last forward: backward before the next forward
  // throws std::logic_error.
  void set_fused_norm(bool on);
  bool fused_norm() const { return fused_norm_; }
  // torchvision's init: conv kaiming_normal(fan_out, relu), GN gamma 1 / beta 0,
  // fc U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias; except that the last
  // GroupNorm of every bottleneck (gn3) starts with gamma 0 (torchvision's
  // zero_init_residual, as the CullNet authors' code does), so each block starts as the
  // identity. Seeded.
  void init(uint64_t seed);

  const CullNetConfig& config() const { return config_; }
  // 2 x multiply-adds of the convolutions and the fc layer at (batch, C_in, S, S).
  double flops(int64_t batch = 1) const;
  int64_t parameter_count();
  std::map<std::string, std::string> metadata() const;  // see network_file.h

 private:
  CullNetConfig config_;
  bool training_ = true;
  bool fused_norm_ = false;
  Conv2d conv1_;
  GroupNorm gn1_;
  ReLU relu_;
  MaxPool2d maxpool_;
  std::vector<std::vector<std::unique_ptr<Bottleneck>>> layers_;  // layer1..layer4
  GlobalAvgPool avgpool_;
  Linear fc_;
  Sigmoid sigmoid_;
  const Tensor* logits_ = nullptr;
};

}  // namespace cullnet::nn::models
