// Conv2d: 2-D convolution, cross-correlation as in PyTorch/Darknet.
//   y(n, co, oh, ow) = b(co) + sum_{ci, kh, kw} W(co, ci, kh, kw) * x(n, ci, oh*s - p + kh, ow*s -
//   p + kw)
// x: (N, Cin, H, W); W: (Cout, Cin, k, k); b: (Cout); y: (N, Cout, Ho, Wo) with
// Ho = (H + 2p - k) / s + 1 (zero padding).
//
// Kernels (nn/kernels/conv_algorithm.h): the reference loops, im2col + GEMM, or
// Winograd F(4x4, 3x3) for 3x3 stride-1 forward and backward-data, and F(3x3, 4x4) for
// their backward-weights (nn/kernels/winograd.h). set_algorithm()
// picks per layer; Default follows the process-wide default (env CULLNET_CONV_ALGO).
// Auto's choice depends on the mode: inference keeps the Winograd transform, training
// rebuilds it every call, so small batches of small images run im2col in training
// (winograd_pays_off).
//
// Weights start at zero: the network that owns the layer initialises them.
//
// Winograd weight transforms: in training mode each forward and backward-data makes its
// own in the thread's Workspace (the optimiser changes the weights every step), with the
// Eigen GEMM straight in the packed layout its GEMMs read (winograd.h, *_per_call), so
// the layer keeps none; in inference mode the forward's is computed on the first forward
// after set_training(false) or invalidate_weights(), and kept. Whoever writes weight.value or
// bias.value of a layer in inference mode (a loader, BatchNorm folding) must call
// invalidate_weights(); a forward that finds sampled weights changed since then throws
// std::logic_error.
//
// In inference mode with the Eigen GEMM (gemm.h, the default) the forward's GEMM operand
// -- W for im2col, the 36 U(xi) for Winograd -- is kept packed in Eigen's panel layout
// under the same rule, so a forward reads the weights once instead of packing them again
// (a pass that read and wrote every weight, or every U, per call: perf put Eigen's
// packing of them at 7-10 % of CullNet's forward on 6 patches). Winograd's plain
// transform is released once packed; im2col's packed W is one more copy of the weights
// (peak RSS of the full-width forwards went from 1.57 to 1.78 GiB with it).
//
// A fused output activation (set_fused_leaky_relu) is applied in the conv's output pass;
// it is meant for inference (ConvBnAct) and backward() refuses to run with one.
#pragma once

#include "nn/kernels/conv_algorithm.h"
#include "nn/kernels/conv_geometry.h"
#include "nn/kernels/gemm.h"
#include "nn/kernels/winograd.h"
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
  // Not copyable: the packed operands point into this layer's own tensors (moving keeps
  // the buffers, so it is allowed).
  Conv2d(const Conv2d&) = delete;
  Conv2d& operator=(const Conv2d&) = delete;
  Conv2d(Conv2d&&) = default;
  Conv2d& operator=(Conv2d&&) = default;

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
  // The forward's plain Winograd transform, cached (inference without the packed one).
  const Tensor& prepare_winograd();
  // The packed forward operand for algorithm a (Im2col or Winograd) on g, built if need be;
  // null outside inference or with another GEMM kernel than Eigen.
  bool use_packed() const;
  const PreparedA* packed_weights(const ConvGeometry& g);
  const PreparedU* packed_transforms(const ConvGeometry& g);
  void check_fingerprint() const;

  Conv2dOptions options_;
  ConvAlgorithm algorithm_ = ConvAlgorithm::Default;
  bool fused_leaky_ = false;
  float fused_slope_ = 0.1f;
  bool input_gradient_ = true;
  const Tensor* x_ = nullptr;
  Tensor y_, dx_;

  // The forward's Winograd weight transform (36, Cout, Cin), valid while winograd_valid_
  // is set; fingerprint_ samples the weights it (or the packed operand) was made from.
  Tensor winograd_;
  bool winograd_valid_ = false;
  double fingerprint_ = 0;
  // The packed forward operand (see the top of this file): for packed_algorithm_ (Im2col:
  // packed_w_, Winograd: packed_u_), none while it is Default.
  Tensor packed_;
  PreparedA packed_w_;
  PreparedU packed_u_;
  ConvAlgorithm packed_algorithm_ = ConvAlgorithm::Default;
};

}  // namespace cullnet::nn
