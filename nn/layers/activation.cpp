#include "nn/layers/activation.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/reference/activation_ref.h"

namespace cullnet::nn {

namespace {

using ConstArrayMap = Eigen::Map<const Eigen::ArrayXf>;

void require_forward_done(const Tensor& saved, const Tensor& dy, const char* what) {
  if (saved.rank() == 0) throw std::logic_error(std::string(what) + ": called before forward");
  if (dy.shape() != saved.shape()) require_same_shape(dy, saved, what);
}

}  // namespace

const Tensor& ReLU::forward(const Tensor& x) {
  y_.resize(x.shape());
  if (use_reference_) {
    reference::relu_forward(x.data(), x.numel(), y_.data());
    return y_;
  }
  detail::parallel_ranges(x.numel(), [&](int64_t b, int64_t e) {
    Eigen::Map<Eigen::ArrayXf>(y_.data() + b, e - b) =
        ConstArrayMap(x.data() + b, e - b).cwiseMax(0.f);
  });
  return y_;
}

const Tensor& ReLU::backward(const Tensor& dy) {
  require_forward_done(y_, dy, "ReLU::backward dy");
  dx_.resize(dy.shape());
  if (use_reference_) {
    reference::relu_backward(y_.data(), dy.data(), dy.numel(), dx_.data());
    return dx_;
  }
  detail::parallel_ranges(dy.numel(), [&](int64_t b, int64_t e) {
    const ConstArrayMap y(y_.data() + b, e - b), g(dy.data() + b, e - b);
    Eigen::Map<Eigen::ArrayXf>(dx_.data() + b, e - b) = (y > 0.f).select(g, 0.f);
  });
  return dx_;
}

const Tensor& LeakyReLU::forward(const Tensor& x) {
  x_ = &x;
  y_.resize(x.shape());
  if (use_reference_) {
    reference::leaky_relu_forward(x.data(), x.numel(), slope_, y_.data());
    return y_;
  }
  detail::parallel_ranges(x.numel(), [&](int64_t b, int64_t e) {
    const ConstArrayMap xs(x.data() + b, e - b);
    Eigen::Map<Eigen::ArrayXf>(y_.data() + b, e - b) = (xs > 0.f).select(xs, slope_ * xs);
  });
  return y_;
}

const Tensor& LeakyReLU::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error("LeakyReLU::backward: called before forward");
  if (dy.shape() != x_->shape()) require_same_shape(dy, *x_, "LeakyReLU::backward dy");
  dx_.resize(dy.shape());
  if (use_reference_) {
    reference::leaky_relu_backward(x_->data(), dy.data(), dy.numel(), slope_, dx_.data());
    return dx_;
  }
  detail::parallel_ranges(dy.numel(), [&](int64_t b, int64_t e) {
    const ConstArrayMap xs(x_->data() + b, e - b), g(dy.data() + b, e - b);
    Eigen::Map<Eigen::ArrayXf>(dx_.data() + b, e - b) = (xs > 0.f).select(g, slope_ * g);
  });
  return dx_;
}

const Tensor& Sigmoid::forward(const Tensor& x) {
  y_.resize(x.shape());
  if (use_reference_) {
    reference::sigmoid_forward(x.data(), x.numel(), y_.data());
    return y_;
  }
  detail::parallel_ranges(x.numel(), [&](int64_t b, int64_t e) {
    Eigen::Map<Eigen::ArrayXf>(y_.data() + b, e - b) =
        ConstArrayMap(x.data() + b, e - b).logistic();
  });
  return y_;
}

const Tensor& Sigmoid::backward(const Tensor& dy) {
  require_forward_done(y_, dy, "Sigmoid::backward dy");
  dx_.resize(dy.shape());
  if (use_reference_) {
    reference::sigmoid_backward(y_.data(), dy.data(), dy.numel(), dx_.data());
    return dx_;
  }
  detail::parallel_ranges(dy.numel(), [&](int64_t b, int64_t e) {
    const ConstArrayMap y(y_.data() + b, e - b), g(dy.data() + b, e - b);
    Eigen::Map<Eigen::ArrayXf>(dx_.data() + b, e - b) = g * y * (1.f - y);
  });
  return dx_;
}

}  // namespace cullnet::nn
