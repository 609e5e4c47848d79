#include "nn/layers/linear.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <stdexcept>

#include "nn/reference/linear_ref.h"

namespace cullnet::nn {

namespace {

using RowMajor = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatrixMap = Eigen::Map<RowMajor>;
using ConstMatrixMap = Eigen::Map<const RowMajor>;

}  // namespace

Linear::Linear(int64_t in_features, int64_t out_features, bool bias)
    : in_(in_features), out_(out_features), has_bias_(bias) {
  if (in_features <= 0 || out_features <= 0)
    throw std::invalid_argument("Linear: features must be positive, got in " +
                                std::to_string(in_features) + ", out " +
                                std::to_string(out_features));
  weight.init({out_features, in_features}, true);
  if (bias) this->bias.init({out_features}, false);
}

void Linear::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  out.push_back({prefix + "weight", &weight.value, &weight});
  if (has_bias_) out.push_back({prefix + "bias", &bias.value, &bias});
}

const Tensor& Linear::forward(const Tensor& x) {
  const bool flat = x.rank() == 2 && x.dim(1) == in_;
  const bool pooled = x.rank() == 4 && x.dim(1) == in_ && x.dim(2) == 1 && x.dim(3) == 1;
  if (!flat && !pooled)
    throw ShapeError("Linear(" + std::to_string(in_) + ", " + std::to_string(out_) +
                     ") input: expected (N, " + std::to_string(in_) + ") or (N, " +
                     std::to_string(in_) + ", 1, 1), got " + x.shape().str());
  x_ = &x;
  const int64_t N = x.dim(0);
  y_.resize({N, out_});
  const float* b = has_bias_ ? bias.value.data() : nullptr;
  if (use_reference_) {
    reference::linear_forward(x.data(), N, in_, out_, weight.value.data(), b, y_.data());
    return y_;
  }
  MatrixMap Y(y_.data(), N, out_);
  Y.noalias() =
      ConstMatrixMap(x.data(), N, in_) * ConstMatrixMap(weight.value.data(), out_, in_).transpose();
  if (b) Y.rowwise() += Eigen::Map<const Eigen::RowVectorXf>(b, out_);
  return y_;
}

const Tensor& Linear::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error("Linear::backward: called before forward");
  const int64_t N = x_->dim(0);
  if (dy.shape() != Shape{N, out_})
    require_shape(dy, {N, out_},
                  "Linear(" + std::to_string(in_) + ", " + std::to_string(out_) + ")::backward dy");
  dx_.resize(x_->shape());
  float* db = has_bias_ ? bias.grad.data() : nullptr;
  if (use_reference_) {
    reference::linear_backward(x_->data(), dy.data(), N, in_, out_, weight.value.data(), dx_.data(),
                               weight.grad.data(), db);
    return dx_;
  }
  const ConstMatrixMap dY(dy.data(), N, out_), X(x_->data(), N, in_);
  MatrixMap(dx_.data(), N, in_).noalias() = dY * ConstMatrixMap(weight.value.data(), out_, in_);
  MatrixMap(weight.grad.data(), out_, in_).noalias() += dY.transpose() * X;
  if (db) Eigen::Map<Eigen::RowVectorXf>(db, out_) += dY.colwise().sum();
  return dx_;
}

}  // namespace cullnet::nn
