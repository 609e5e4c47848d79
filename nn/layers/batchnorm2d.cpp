#include "nn/layers/batchnorm2d.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <cmath>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/reference/batchnorm2d_ref.h"

namespace cullnet::nn {

namespace {

using ConstArrayMap = Eigen::Map<const Eigen::ArrayXf>;
using ArrayMap = Eigen::Map<Eigen::ArrayXf>;
using detail::kParallelMinElements;

}  // namespace

BatchNorm2d::BatchNorm2d(int64_t channels, float eps, float momentum)
    : channels_(channels), eps_(eps), momentum_(momentum) {
  if (channels <= 0)
    throw std::invalid_argument("BatchNorm2d: channels must be positive, got " +
                                std::to_string(channels));
  weight.init({channels}, false);
  weight.value.fill(1.f);
  bias.init({channels}, false);
  running_mean = Tensor({channels});
  running_var = Tensor({channels});
  running_var.fill(1.f);
  mean_.resize({channels});
  var_.resize({channels});
  inv_std_.resize({channels});
}

void BatchNorm2d::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  out.push_back({prefix + "weight", &weight.value, &weight});
  out.push_back({prefix + "bias", &bias.value, &bias});
  out.push_back({prefix + "running_mean", &running_mean, nullptr});
  out.push_back({prefix + "running_var", &running_var, nullptr});
}

const Tensor& BatchNorm2d::forward(const Tensor& x) {
  // Messages are built only on failure: forward allocates nothing once shapes are stable.
  auto what = [&] { return "BatchNorm2d(" + std::to_string(channels_) + ") input"; };
  if (x.rank() != 4 || x.c() != channels_)
    throw ShapeError(what() + ": expected (N, " + std::to_string(channels_) + ", H, W), got " +
                     x.shape().str());
  const int64_t N = x.n(), C = channels_, HW = x.h() * x.w(), M = N * HW;
  if (training_ && M < 2)
    throw ShapeError(what() + ": training needs more than one value per channel, got " +
                     x.shape().str());
  x_ = &x;
  batch_stats_ = training_;
  y_.resize(x.shape());

  if (!training_) {
    for (int64_t c = 0; c < C; ++c) {
      mean_[c] = running_mean[c];
      var_[c] = running_var[c];
      inv_std_[c] = 1.f / std::sqrt(var_[c] + eps_);
    }
  }
  if (use_reference_) {
    if (training_)
      reference::batchnorm2d_forward_train(x.data(), N, C, HW, weight.value.data(),
                                           bias.value.data(), eps_, y_.data(), mean_.data(),
                                           var_.data());
    else
      reference::batchnorm2d_forward_infer(x.data(), N, C, HW, weight.value.data(),
                                           bias.value.data(), mean_.data(), var_.data(), eps_,
                                           y_.data());
  } else {
    forward_fast(x);
  }

  if (training_) {
    // PyTorch: running_var tracks the unbiased batch variance.
    const float unbias = static_cast<float>(M) / static_cast<float>(M - 1);
    for (int64_t c = 0; c < C; ++c) {
      inv_std_[c] = 1.f / std::sqrt(var_[c] + eps_);
      running_mean[c] = (1 - momentum_) * running_mean[c] + momentum_ * mean_[c];
      running_var[c] = (1 - momentum_) * running_var[c] + momentum_ * unbias * var_[c];
    }
  }
  return y_;
}

void BatchNorm2d::forward_fast(const Tensor& x) {
  const int64_t N = x.n(), C = channels_, HW = x.h() * x.w();
  const double M = static_cast<double>(N * HW);
  const bool batch = training_;
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t c = 0; c < C; ++c) {
    float mu = mean_[c], inv_std = inv_std_[c];
    if (batch) {
      // Two passes (mean, then squared deviations); per-plane sums in float, across
      // planes in double.
      double sum = 0;
      for (int64_t n = 0; n < N; ++n) sum += ConstArrayMap(x.data() + (n * C + c) * HW, HW).sum();
      mu = static_cast<float>(sum / M);
      double sq = 0;
      for (int64_t n = 0; n < N; ++n)
        sq += (ConstArrayMap(x.data() + (n * C + c) * HW, HW) - mu).square().sum();
      const float var = static_cast<float>(sq / M);
      inv_std = 1.f / std::sqrt(var + eps_);
      mean_[c] = mu;
      var_[c] = var;
    }
    const float scale = weight.value[c] * inv_std, beta = bias.value[c];
    for (int64_t n = 0; n < N; ++n)
      ArrayMap(y_.data() + (n * C + c) * HW, HW) =
          (ConstArrayMap(x.data() + (n * C + c) * HW, HW) - mu) * scale + beta;
  }
}

const Tensor& BatchNorm2d::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error("BatchNorm2d::backward: called before forward");
  if (dy.shape() != x_->shape())
    require_same_shape(dy, *x_, "BatchNorm2d(" + std::to_string(channels_) + ")::backward dy");
  dx_.resize(dy.shape());
  if (use_reference_) {
    const int64_t HW = dy.h() * dy.w();
    reference::batchnorm2d_backward(x_->data(), dy.data(), dy.n(), channels_, HW,
                                    weight.value.data(), mean_.data(), var_.data(), eps_,
                                    batch_stats_, dx_.data(), weight.grad.data(), bias.grad.data());
  } else {
    backward_fast(dy);
  }
  return dx_;
}

// With xhat = (x - mu) inv_std, S1 = sum dy, S2 = sum dy xhat over (N, H, W):
//   dgamma += S2, dbeta += S1,
//   dx = gamma inv_std (dy - S1/M - xhat S2/M)      (batch statistics)
//      = a dy + b (x - mu) + d,  a = gamma inv_std, b = -a inv_std S2/M, d = -a S1/M;
//   dx = a dy                                        (running statistics: constants).
void BatchNorm2d::backward_fast(const Tensor& dy) {
  const Tensor& x = *x_;
  const int64_t N = x.n(), C = channels_, HW = x.h() * x.w();
  const double M = static_cast<double>(N * HW);
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t c = 0; c < C; ++c) {
    const float mu = mean_[c], inv_std = inv_std_[c];
    double s1 = 0, s2 = 0;
    for (int64_t n = 0; n < N; ++n) {
      const ConstArrayMap g(dy.data() + (n * C + c) * HW, HW);
      s1 += g.sum();
      s2 += (g * (ConstArrayMap(x.data() + (n * C + c) * HW, HW) - mu)).sum();
    }
    s2 *= inv_std;
    weight.grad[c] += static_cast<float>(s2);
    bias.grad[c] += static_cast<float>(s1);
    const float a = weight.value[c] * inv_std;
    const float b = batch_stats_ ? static_cast<float>(-a * inv_std * s2 / M) : 0.f;
    const float d = batch_stats_ ? static_cast<float>(-a * s1 / M) : 0.f;
    for (int64_t n = 0; n < N; ++n)
      ArrayMap(dx_.data() + (n * C + c) * HW, HW) =
          a * ConstArrayMap(dy.data() + (n * C + c) * HW, HW) +
          b * (ConstArrayMap(x.data() + (n * C + c) * HW, HW) - mu) + d;
  }
}

}  // namespace cullnet::nn
