#include "nn/layers/conv2d.h"

#include <cmath>
#include <stdexcept>

#include "nn/kernels/conv_im2col.h"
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

Conv2d::Conv2d(const Conv2dOptions& o) : options_(o) {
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
  winograd_valid_ = false;
  packed_algorithm_ = ConvAlgorithm::Default;
}

void Conv2d::check_fingerprint() const {
  if (sample_fingerprint(weight.value) != fingerprint_)
    throw std::logic_error(
        "Conv2d: weights changed in inference mode without invalidate_weights() (see "
        "conv2d.h)");
}

const Tensor& Conv2d::prepare_winograd() {
  if (winograd_valid_) {
    check_fingerprint();
    return winograd_;
  }
  const int64_t Cout = options_.out_channels, Cin = options_.in_channels;
  winograd_.resize({kWinogradPositions, Cout, Cin});
  winograd_transform_weights(weight.value.data(), Cout, Cin, false, winograd_.data());
  winograd_valid_ = true;
  fingerprint_ = sample_fingerprint(weight.value);
  return winograd_;
}

bool Conv2d::use_packed() const {
  return !training_ && default_gemm_kernel() == GemmKernel::Eigen;
}

const PreparedA* Conv2d::packed_weights(const ConvGeometry& g) {
  if (!use_packed()) return nullptr;
  if (packed_algorithm_ == ConvAlgorithm::Im2col) {
    check_fingerprint();
    return &packed_w_;
  }
  const int64_t K = g.K();
  packed_.resize({PreparedA::packed_floats(g.Cout, K)});
  packed_w_.prepare(GemmKernel::Eigen, g.Cout, K, MatrixView::row_major(weight.value.data(), K),
                    packed_.data(), g.N * g.P(), 2);
  packed_algorithm_ = ConvAlgorithm::Im2col;
  fingerprint_ = sample_fingerprint(weight.value);
  return &packed_w_;
}

const PreparedU* Conv2d::packed_transforms(const ConvGeometry& g) {
  if (!use_packed()) return nullptr;
  if (packed_algorithm_ == ConvAlgorithm::Winograd) {
    check_fingerprint();
    return &packed_u_;
  }
  const Tensor& u = prepare_winograd();
  packed_.resize({winograd_prepared_floats(g)});
  winograd_prepare_transforms(g, GemmKernel::Eigen, u.data(), packed_.data(), packed_u_);
  // The packed copy is all the forwards read (Eigen): release the plain one.
  winograd_ = Tensor();
  winograd_valid_ = false;
  packed_algorithm_ = ConvAlgorithm::Winograd;
  return &packed_u_;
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
  } else if (a == ConvAlgorithm::Winograd) {
    const PreparedU* packed = packed_transforms(g);
    winograd_conv_forward(g, x.data(), packed ? nullptr : prepare_winograd().data(), epilogue,
                          y_.data(), packed);
  } else {
    im2col_conv_forward(g, x.data(), weight.value.data(), epilogue, y_.data(), packed_weights(g));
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
