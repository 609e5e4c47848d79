#include "nn/layers/conv2d.h"

#include <cmath>
#include <stdexcept>

#include "nn/kernels/conv_im2col.h"
#include "nn/kernels/gemm.h"
#include "nn/kernels/winograd.h"
#include "nn/kernels/winograd_policy.h"
#include "nn/reference/conv2d_ref.h"

namespace cullnet::nn {

namespace {

// A cheap sample of a weight tensor (64 strided elements, position-weighted) that
// changes when a loader or optimiser writes the weights, to catch stale transforms.
double sample_fingerprint(const Tensor& t) {
  if (t.empty()) return 0;
  const int64_t step = std::max<int64_t>(1, t.numel() / 64);
  double s = 0;
  for (int64_t i = 0, j = 1; i < t.numel(); i += step, ++j) s += j * static_cast<double>(t[i]);
  return s;
}

}  // namespace

// What inference keeps of the weights: the forward's Winograd transform (36, Cout, Cin),
// valid while winograd_valid is set, and the packed forward operand for packed_algorithm
// (Im2col: packed_w, Winograd: packed_u; none while it is Default), both in Eigen's panel
// layout in `packed`. fingerprint samples the weights they were made from.
struct Conv2d::Derived {
  Tensor winograd;
  bool winograd_valid = false;
  double fingerprint = 0;
  Tensor packed;
  PreparedA packed_w;
  PreparedU packed_u;
  ConvAlgorithm packed_algorithm = ConvAlgorithm::Default;

  void invalidate() {
    winograd_valid = false;
    packed_algorithm = ConvAlgorithm::Default;
  }
  void check_fingerprint(const Tensor& weights) const {
    if (sample_fingerprint(weights) != fingerprint)
      throw std::logic_error(
          "Conv2d: weights changed in inference mode without invalidate_weights() (see "
          "conv2d.h)");
  }
  // The forward's plain Winograd transform of w (Cout, Cin, 3, 3), cached.
  const Tensor& winograd_transform(const Tensor& w) {
    if (winograd_valid) {
      check_fingerprint(w);
      return winograd;
    }
    const int64_t Cout = w.shape()[0], Cin = w.shape()[1];
    winograd.resize({kWinogradPositions, Cout, Cin});
    winograd_transform_weights(w.data(), Cout, Cin, false, winograd.data());
    winograd_valid = true;
    fingerprint = sample_fingerprint(w);
    return winograd;
  }
  // W packed for im2col's forward on g, built if need be.
  const PreparedA* packed_weights(const ConvGeometry& g, const Tensor& w) {
    if (packed_algorithm == ConvAlgorithm::Im2col) {
      check_fingerprint(w);
      return &packed_w;
    }
    const int64_t K = g.K();
    packed.resize({PreparedA::packed_floats(g.Cout, K)});
    packed_w.prepare(GemmKernel::Eigen, g.Cout, K, MatrixView::row_major(w.data(), K),
                     packed.data(), g.N * g.P(), 2);
    packed_algorithm = ConvAlgorithm::Im2col;
    fingerprint = sample_fingerprint(w);
    return &packed_w;
  }
  // The 36 U(xi) packed for Winograd's forward on g, built if need be.
  const PreparedU* packed_transforms(const ConvGeometry& g, const Tensor& w) {
    if (packed_algorithm == ConvAlgorithm::Winograd) {
      check_fingerprint(w);
      return &packed_u;
    }
    const Tensor& u = winograd_transform(w);
    packed.resize({winograd_prepared_floats(g)});
    winograd_prepare_transforms(g, GemmKernel::Eigen, u.data(), packed.data(), packed_u);
    // The packed copy is all the forwards read (Eigen): release the plain one.
    winograd = Tensor();
    winograd_valid = false;
    packed_algorithm = ConvAlgorithm::Winograd;
    return &packed_u;
  }
};

Conv2d::Conv2d(Conv2d&&) noexcept = default;
Conv2d& Conv2d::operator=(Conv2d&&) noexcept = default;
Conv2d::~Conv2d() = default;

Conv2d::Conv2d(const Conv2dOptions& o) : options_(o), derived_(std::make_unique<Derived>()) {
  if (o.in_channels < 1 || o.out_channels < 1 || o.kernel < 1 || o.stride < 1 || o.padding < 0)
    throw std::invalid_argument(
        "Conv2d: need in_channels, out_channels, kernel, stride >= 1 and padding >= 0, got in=" +
        std::to_string(o.in_channels) + " out=" + std::to_string(o.out_channels) +
        " kernel=" + std::to_string(o.kernel) + " stride=" + std::to_string(o.stride) +
        " padding=" + std::to_string(o.padding));
  weight.init({o.out_channels, o.in_channels, o.kernel, o.kernel}, true);
  if (o.bias) bias.init({o.out_channels}, false);
}

ConvGeometry Conv2d::geometry(const Shape& in) const {
  if (in.rank() != 4 || in[1] != options_.in_channels)
    throw ShapeError("Conv2d(" + std::to_string(options_.in_channels) + " -> " +
                     std::to_string(options_.out_channels) + "): expected input (N, " +
                     std::to_string(options_.in_channels) + ", H, W), got " + in.str());
  if (in[2] + 2 * options_.padding < options_.kernel ||
      in[3] + 2 * options_.padding < options_.kernel)
    throw ShapeError("Conv2d: input " + in.str() + " smaller than kernel " +
                     std::to_string(options_.kernel) + " with padding " +
                     std::to_string(options_.padding));
  return ConvGeometry::make(in[0], in[1], in[2], in[3], options_.out_channels, options_.kernel,
                            options_.stride, options_.padding);
}

Shape Conv2d::output_shape(const Shape& input) const {
  const ConvGeometry g = geometry(input);
  return {g.N, g.Cout, g.Ho, g.Wo};
}

double Conv2d::flops(const Shape& input) const {
  return geometry(input).flops();
}

ConvAlgorithm Conv2d::resolve(const ConvGeometry& g, Pass pass) const {
  const ConvAlgorithm a =
      algorithm_ == ConvAlgorithm::Default ? default_conv_algorithm() : algorithm_;
  if (a == ConvAlgorithm::Reference || a == ConvAlgorithm::Im2col) return a;
  // Backward-weights runs wherever the forward can; backward-data needs padding <= 2.
  const bool applicable = pass == Pass::BackwardData ? winograd_backward_data_applicable(g)
                                                     : winograd_forward_applicable(g);
  if (!applicable) return ConvAlgorithm::Im2col;
  if (a == ConvAlgorithm::Winograd) return a;
  // Training rebuilds the transform on every call, inference keeps it (conv2d.h); the
  // backward passes only run in training.
  const bool per_call = pass != Pass::Forward || training_;
  return winograd_pays_off(g, per_call) ? ConvAlgorithm::Winograd : ConvAlgorithm::Im2col;
}

ConvAlgorithm Conv2d::forward_algorithm(const Shape& input) const {
  return resolve(geometry(input), Pass::Forward);
}
ConvAlgorithm Conv2d::backward_data_algorithm(const Shape& input) const {
  return resolve(geometry(input), Pass::BackwardData);
}
ConvAlgorithm Conv2d::backward_weights_algorithm(const Shape& input) const {
  return resolve(geometry(input), Pass::BackwardWeights);
}

void Conv2d::set_fused_leaky_relu(float slope) {
  fused_leaky_ = true;
  fused_slope_ = slope;
}

void Conv2d::set_training(bool training) {
  Layer::set_training(training);
  invalidate_weights();
  if (!training) x_ = nullptr;
}

void Conv2d::invalidate_weights() {
  if (derived_) derived_->invalidate();
}

const Tensor& Conv2d::forward(const Tensor& x) {
  const ConvGeometry g = geometry(x.shape());
  y_.resize({g.N, g.Cout, g.Ho, g.Wo});
  const float* b = options_.bias ? bias.value.data() : nullptr;
  const ConvAlgorithm a = resolve(g, Pass::Forward);
  ConvEpilogue epilogue;
  epilogue.bias = b;
  epilogue.leaky_relu = fused_leaky_;
  epilogue.slope = fused_slope_;
  if (a == ConvAlgorithm::Reference) {
    reference::conv2d_forward<float>(g, x.data(), weight.value.data(), b, y_.data());
    for (int64_t n = 0; n < g.N; ++n)  // the bias is in y already; apply the activation
      ConvEpilogue{nullptr, fused_leaky_, fused_slope_}.apply(y_.data() + n * g.Cout * g.P(), 0,
                                                              g.Cout, g.P(), g.P());
  } else if (a == ConvAlgorithm::Winograd && training_) {
    winograd_conv_forward_per_call(g, x.data(), weight.value.data(), epilogue, y_.data());
  } else {
    // Inference keeps the packed operand with the Eigen GEMM (Winograd's plain transform
    // with another); training packs W in the call.
    const bool packed = !training_ && default_gemm_kernel() == GemmKernel::Eigen;
    if (a == ConvAlgorithm::Winograd && packed)
      winograd_conv_forward(g, x.data(), nullptr, epilogue, y_.data(),
                            derived_->packed_transforms(g, weight.value));
    else if (a == ConvAlgorithm::Winograd)
      winograd_conv_forward(g, x.data(), derived_->winograd_transform(weight.value).data(),
                            epilogue, y_.data());
    else
      im2col_conv_forward(g, x.data(), weight.value.data(), epilogue, y_.data(),
                          packed ? derived_->packed_weights(g, weight.value) : nullptr);
  }
  x_ = training_ ? &x : nullptr;
  return y_;
}

const Tensor& Conv2d::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error("Conv2d::backward: no training-mode forward before it");
  if (fused_leaky_)
    throw std::logic_error("Conv2d::backward: a fused activation is for inference only");
  const ConvGeometry g = geometry(x_->shape());
  require_shape(dy, {g.N, g.Cout, g.Ho, g.Wo}, "Conv2d::backward dy");
  dx_.resize(input_gradient_ ? x_->shape() : Shape{0});
  float* db = options_.bias ? bias.grad.data() : nullptr;
  const ConvAlgorithm data_algorithm = resolve(g, Pass::BackwardData);
  if (data_algorithm == ConvAlgorithm::Reference) {
    if (input_gradient_)
      reference::conv2d_backward_data<float>(g, dy.data(), weight.value.data(), dx_.data());
    reference::conv2d_backward_weights<float>(g, x_->data(), dy.data(), weight.grad.data());
    if (db) reference::conv2d_backward_bias<float>(g, dy.data(), db);
    return dx_;
  }
  if (input_gradient_ && data_algorithm == ConvAlgorithm::Winograd)
    winograd_conv_backward_data_per_call(g, dy.data(), weight.value.data(), dx_.data());
  else if (input_gradient_)
    im2col_conv_backward_data(g, dy.data(), weight.value.data(), dx_.data());
  if (resolve(g, Pass::BackwardWeights) == ConvAlgorithm::Winograd)
    winograd_conv_backward_weights(g, x_->data(), dy.data(), weight.grad.data(), db);
  else
    im2col_conv_backward_weights(g, x_->data(), dy.data(), weight.grad.data(), db);
  return dx_;
}

void Conv2d::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  out.push_back({prefix + "weight", &weight.value, &weight});
  if (options_.bias) out.push_back({prefix + "bias", &bias.value, &bias});
}

}  // namespace cullnet::nn
