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

void BatchNorm2d::set_fused_leaky_relu(float slope) {
  if (!(slope > 0))
    throw std::invalid_argument("BatchNorm2d: a fused LeakyReLU needs a slope > 0, got " +
                                std::to_string(slope));
  fused_leaky_ = true;
  slope_ = slope;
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
    if (fused_leaky_)
      for (int64_t i = 0; i < y_.numel(); ++i) y_[i] = y_[i] > 0 ? y_[i] : slope_ * y_[i];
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
    for (int64_t n = 0; n < N; ++n) {
      ArrayMap y(y_.data() + (n * C + c) * HW, HW);
      const auto z = (ConstArrayMap(x.data() + (n * C + c) * HW, HW) - mu) * scale + beta;
      if (fused_leaky_)
        y = (z > 0.f).select(z, slope_ * z);
      else
        y = z;
    }
  }
}

const Tensor& BatchNorm2d::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error("BatchNorm2d::backward: called before forward");
  if (dy.shape() != x_->shape())
    require_same_shape(dy, *x_, "BatchNorm2d(" + std::to_string(channels_) + ")::backward dy");
  dx_.resize(dy.shape());
  if (use_reference_) {
    const int64_t HW = dy.h() * dy.w();
    const Tensor* g = &dy;
    if (fused_leaky_) {  // dL/d(BN output) = dy LeakyReLU'(.), with y > 0 iff BN(x) > 0
      masked_dy_.resize(dy.shape());
      for (int64_t i = 0; i < dy.numel(); ++i) masked_dy_[i] = y_[i] > 0 ? dy[i] : slope_ * dy[i];
      g = &masked_dy_;
    }
    reference::batchnorm2d_backward(x_->data(), g->data(), dy.n(), channels_, HW,
                                    weight.value.data(), mean_.data(), var_.data(), eps_,
                                    batch_stats_, dx_.data(), weight.grad.data(), bias.grad.data());
  } else {
    backward_fast(dy);
  }
  return dx_;
}

// With xhat = (x - mu) inv_std, S1 = sum dy, S2 = sum dy xhat over (N, H, W) (dy: dL/d(BN
// output), with a fused activation dy LeakyReLU'(y), recomputed in both passes):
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
      const int64_t at = (n * C + c) * HW;
      const ConstArrayMap dyp(dy.data() + at, HW), xp(x.data() + at, HW);
      if (fused_leaky_) {
        const auto g = (ConstArrayMap(y_.data() + at, HW) > 0.f).select(dyp, slope_ * dyp);
        s1 += g.sum();
        s2 += (g * (xp - mu)).sum();
      } else {
        s1 += dyp.sum();
        s2 += (dyp * (xp - mu)).sum();
      }
    }
    s2 *= inv_std;
    weight.grad[c] += static_cast<float>(s2);
    bias.grad[c] += static_cast<float>(s1);
    const float a = weight.value[c] * inv_std;
    const float b = batch_stats_ ? static_cast<float>(-a * inv_std * s2 / M) : 0.f;
    const float d = batch_stats_ ? static_cast<float>(-a * s1 / M) : 0.f;
    for (int64_t n = 0; n < N; ++n) {
      const int64_t at = (n * C + c) * HW;
      const ConstArrayMap dyp(dy.data() + at, HW), xp(x.data() + at, HW);
      ArrayMap dx(dx_.data() + at, HW);
      if (fused_leaky_)
        dx = a * (ConstArrayMap(y_.data() + at, HW) > 0.f).select(dyp, slope_ * dyp) +
             b * (xp - mu) + d;
      else
        dx = a * dyp + b * (xp - mu) + d;
    }
  }
}

}  // namespace cullnet::nn
