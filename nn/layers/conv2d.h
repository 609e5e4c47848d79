// Conv2d: 2-D convolution, cross-correlation as in PyTorch/Darknet.
// clang-format off
//   y(n, co, oh, ow) = b(co) + sum_{ci,kh,kw} W(co, ci, kh, kw) x(n, ci, oh s - p + kh, ow s - p + kw)
// clang-format on
// x: (N, Cin, H, W); W: (Cout, Cin, k, k); b: (Cout); y: (N, Cout, Ho, Wo) with
// Ho = (H + 2p - k) / s + 1 (zero padding).
//
// Kernels (nn/kernels/conv_algorithm.h): the reference loops, im2col + GEMM, or
// Winograd F(4x4, 3x3) for 3x3 stride-1 forward and backward-data, and F(3x3, 4x4) for
// their backward-weights. set_algorithm() picks per layer; Default follows the
// process-wide default (the switch CULLNET_CONV_ALGO, nn/switches.h). Auto's choice
// depends on the mode: inference keeps the Winograd transform, training rebuilds it every
// call, so small batches of small images run im2col in training.
//
// Weights start at zero: the network that owns the layer initialises them.
//
// Weights derived for the kernels: in training mode each forward and backward-data makes
// its own Winograd transform in the thread's Workspace (the optimiser changes the weights
// every step), so the layer keeps none; in inference mode the forward's is computed on the
// first forward after set_training(false) or invalidate_weights(), and kept. Whoever writes
// weight.value or bias.value of a layer in inference mode (a loader, BatchNorm folding)
// must call invalidate_weights(); a forward that finds sampled weights changed since then
// throws std::logic_error.
//
// In inference mode with the Eigen GEMM (the default) the forward's GEMM operand -- W for
// im2col, the 36 U(xi) for Winograd -- is kept packed in Eigen's panel layout under the
// same rule, so a forward reads the weights once instead of packing them again; for im2col
// that is one more copy of the weights (docs/kernels.md, "Packed operands kept in
// inference"). Winograd's plain transform is released once packed.
//
// A fused output activation (set_fused_leaky_relu) is applied in the conv's output pass;
// it is meant for inference (ConvBnAct) and backward() refuses to run with one.
#pragma once

#include <memory>

#include "nn/kernels/conv_algorithm.h"
#include "nn/kernels/conv_geometry.h"
#include "nn/layer.h"

namespace cullnet::nn {

struct Conv2dOptions {
  int64_t in_channels = 0;
  int64_t out_channels = 0;
  int64_t kernel = 1;
  int64_t stride = 1;
  int64_t padding = 0;
  bool bias = true;
};

class Conv2d : public Layer {
 public:
  explicit Conv2d(const Conv2dOptions& options);
  // Not copyable: the packed operands point into this layer's own buffers (moving keeps
  // the buffers, so it is allowed).
  Conv2d(const Conv2d&) = delete;
  Conv2d& operator=(const Conv2d&) = delete;
  Conv2d(Conv2d&&) noexcept;
  Conv2d& operator=(Conv2d&&) noexcept;
  ~Conv2d() override;

  const Tensor& forward(const Tensor& x) override;
  const Tensor& backward(const Tensor& dy) override;
  void collect(const std::string& prefix, std::vector<NamedTensor>& out) override;
  void set_training(bool training) override;

  const Conv2dOptions& options() const { return options_; }
  Shape output_shape(const Shape& input) const;
  // Direct-convolution FLOPs (2 x multiply-adds) for one forward on `input`.
  double flops(const Shape& input) const;
  // The geometry of a forward on `input`; throws ShapeError if it does not fit.
  ConvGeometry geometry(const Shape& input) const;

  // Per-layer kernel choice (Default: the process-wide default).
  void set_algorithm(ConvAlgorithm a) { algorithm_ = a; }
  ConvAlgorithm algorithm() const { return algorithm_; }
  // The kernel each pass actually runs on `input` (Reference, Im2col or Winograd).
  ConvAlgorithm forward_algorithm(const Shape& input) const;
  ConvAlgorithm backward_data_algorithm(const Shape& input) const;
  ConvAlgorithm backward_weights_algorithm(const Shape& input) const;

  // y = LeakyReLU(conv(x)) with this slope, fused into the output pass.
  void set_fused_leaky_relu(float slope);
  void clear_fused_activation() { fused_leaky_ = false; }

  // Drops cached weight transforms; see the rule at the top of this file.
  void invalidate_weights();

  // Whether backward computes dL/dx (default true). A network's first layer needs none in
  // training -- its input is the image -- and skips the backward-data pass; backward then
  // returns an empty tensor of shape (0).
  void set_input_gradient(bool on) { input_gradient_ = on; }
  bool input_gradient() const { return input_gradient_; }

  Parameter weight;  // (Cout, Cin, k, k), decay on
  Parameter bias;    // (Cout), decay off; empty when options.bias is false

 private:
  enum class Pass { Forward, BackwardData, BackwardWeights };
  ConvAlgorithm resolve(const ConvGeometry& g, Pass pass) const;

  Conv2dOptions options_;
  ConvAlgorithm algorithm_ = ConvAlgorithm::Default;
  bool fused_leaky_ = false;
  float fused_slope_ = 0.1f;
  bool input_gradient_ = true;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;
  // What inference keeps of the weights (see the top of this file): conv2d.cpp.
  struct Derived;
  std::unique_ptr<Derived> derived_;
};

}  // namespace cullnet::nn
