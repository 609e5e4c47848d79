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

// Pass 1 of the backward over one (n, c) plane of HW values: s1 += sum g and
// s2 += sum g (x - mu), with g = dy, or with a fused LeakyReLU g = dy LeakyReLU'(y) (y > 0
// iff BN(x) > 0). One pass over dy, x and y, the sums in 16 float lanes that the compiler
// keeps in vector registers (independent lanes need no reassociation), then added up in
// double. Eigen's two reductions read dy and y twice.
template <bool kLeaky>
void plane_sums(const float* dy, const float* x, const float* y, int64_t n, float mu, float slope,
                double& s1, double& s2) {
  constexpr int kLanes = 16;
  float a1[kLanes] = {}, a2[kLanes] = {};
  int64_t i = 0;
  for (; i + kLanes <= n; i += kLanes)
    for (int l = 0; l < kLanes; ++l) {
      float g = dy[i + l];
      if constexpr (kLeaky) g = y[i + l] > 0.f ? g : slope * g;
      a1[l] += g;
      a2[l] += g * (x[i + l] - mu);
    }
  double r1 = 0, r2 = 0;
  for (; i < n; ++i) {
    float g = dy[i];
    if constexpr (kLeaky) g = y[i] > 0.f ? g : slope * g;
    r1 += g;
    r2 += g * (x[i] - mu);
  }
  for (int l = 0; l < kLanes; ++l) r1 += a1[l], r2 += a2[l];
  s1 += r1;
  s2 += r2;
}

// Pass 2 over one plane: dx = a g + b (x - mu) + d.
template <bool kLeaky>
void plane_dx(const float* dy, const float* x, const float* y, int64_t n, float mu, float slope,
              float a, float b, float d, float* dx) {
  for (int64_t i = 0; i < n; ++i) {
    float g = dy[i];
    if constexpr (kLeaky) g = y[i] > 0.f ? g : slope * g;
    dx[i] = a * g + b * (x[i] - mu) + d;
  }
}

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
  const float* y = y_.data();
  const float slope = slope_;
  const bool leaky = fused_leaky_;
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t c = 0; c < C; ++c) {
    const float mu = mean_[c], inv_std = inv_std_[c];
    double s1 = 0, s2 = 0;
    for (int64_t n = 0; n < N; ++n) {
      const int64_t at = (n * C + c) * HW;
      if (leaky)
        plane_sums<true>(dy.data() + at, x.data() + at, y + at, HW, mu, slope, s1, s2);
      else
        plane_sums<false>(dy.data() + at, x.data() + at, y + at, HW, mu, slope, s1, s2);
    }
    s2 *= inv_std;
    weight.grad[c] += static_cast<float>(s2);
    bias.grad[c] += static_cast<float>(s1);
    const float a = weight.value[c] * inv_std;
    const float b = batch_stats_ ? static_cast<float>(-a * inv_std * s2 / M) : 0.f;
    const float d = batch_stats_ ? static_cast<float>(-a * s1 / M) : 0.f;
    for (int64_t n = 0; n < N; ++n) {
      const int64_t at = (n * C + c) * HW;
      if (leaky)
        plane_dx<true>(dy.data() + at, x.data() + at, y + at, HW, mu, slope, a, b, d,
                       dx_.data() + at);
      else
        plane_dx<false>(dy.data() + at, x.data() + at, y + at, HW, mu, slope, a, b, d,
                        dx_.data() + at);
    }
  }
}

}  // namespace cullnet::nn
