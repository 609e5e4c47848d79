#include "nn/layers/groupnorm.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <cmath>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/reference/groupnorm_ref.h"

namespace cullnet::nn {

namespace {

using ConstArrayMap = Eigen::Map<const Eigen::ArrayXf>;
using ArrayMap = Eigen::Map<Eigen::ArrayXf>;
using detail::kParallelMinElements;

}  // namespace

GroupNorm::GroupNorm(int64_t groups, int64_t channels, float eps)
    : groups_(groups), channels_(channels), eps_(eps) {
  if (groups <= 0 || channels <= 0 || channels % groups != 0)
    throw std::invalid_argument("GroupNorm: channels (" + std::to_string(channels) +
                                ") must be a positive multiple of groups (" +
                                std::to_string(groups) + ")");
  weight.init({channels}, false);
  weight.value.fill(1.f);
  bias.init({channels}, false);
}

GroupNorm GroupNorm::with_channels_per_group(int64_t channels_per_group, int64_t channels,
                                             float eps) {
  if (channels_per_group <= 0 || channels <= 0 || channels % channels_per_group != 0)
    throw std::invalid_argument("GroupNorm: channels (" + std::to_string(channels) +
                                ") must be a positive multiple of channels per group (" +
                                std::to_string(channels_per_group) + ")");
  return GroupNorm(channels / channels_per_group, channels, eps);
}

void GroupNorm::collect(const std::string& prefix, std::vector<NamedTensor>& out) {
  out.push_back({prefix + "weight", &weight.value, &weight});
  out.push_back({prefix + "bias", &bias.value, &bias});
}

const Tensor& GroupNorm::forward(const Tensor& x) {
  if (x.rank() != 4 || x.c() != channels_)  // message built only on failure: no allocation
    throw ShapeError("GroupNorm(" + std::to_string(groups_) + ", " + std::to_string(channels_) +
                     ") input" + ": expected (N, " + std::to_string(channels_) + ", H, W), got " +
                     x.shape().str());
  x_ = &x;
  y_.resize(x.shape());
  mean_.resize({x.n(), groups_});
  inv_std_.resize({x.n(), groups_});
  if (use_reference_)
    reference::groupnorm_forward(x.data(), x.n(), channels_, x.h() * x.w(), groups_,
                                 weight.value.data(), bias.value.data(), eps_, y_.data(),
                                 mean_.data(), inv_std_.data());
  else
    forward_fast(x);
  return y_;
}

void GroupNorm::forward_fast(const Tensor& x) {
  const int64_t N = x.n(), C = channels_, G = groups_, Cg = C / G, HW = x.h() * x.w();
  const double M = static_cast<double>(Cg * HW);
  // A group of one sample is a contiguous block of Cg*HW values starting at channel g*Cg.
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t ng = 0; ng < N * G; ++ng) {
    const int64_t n = ng / G, g = ng % G;
    const float* xg = x.data() + (n * C + g * Cg) * HW;
    double sum = 0;
    for (int64_t c = 0; c < Cg; ++c) sum += ConstArrayMap(xg + c * HW, HW).sum();
    const float mu = static_cast<float>(sum / M);
    double sq = 0;
    for (int64_t c = 0; c < Cg; ++c) sq += (ConstArrayMap(xg + c * HW, HW) - mu).square().sum();
    const float inv_std = 1.f / std::sqrt(static_cast<float>(sq / M) + eps_);
    mean_[ng] = mu;
    inv_std_[ng] = inv_std;
    for (int64_t c = 0; c < Cg; ++c) {
      const int64_t ch = g * Cg + c;
      ArrayMap(y_.data() + (n * C + ch) * HW, HW) =
          (ConstArrayMap(xg + c * HW, HW) - mu) * (weight.value[ch] * inv_std) + bias.value[ch];
    }
  }
}

const Tensor& GroupNorm::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error("GroupNorm::backward: called before forward");
  if (dy.shape() != x_->shape())
    require_same_shape(dy, *x_,
                       "GroupNorm(" + std::to_string(groups_) + ", " + std::to_string(channels_) +
                           ")::backward dy");
  dx_.resize(dy.shape());
  if (use_reference_)
    reference::groupnorm_backward(x_->data(), dy.data(), dy.n(), channels_, dy.h() * dy.w(),
                                  groups_, weight.value.data(), mean_.data(), inv_std_.data(),
                                  dx_.data(), weight.grad.data(), bias.grad.data());
  else
    backward_fast(dy);
  return dx_;
}

// Per (n, g), with xhat = (x - mu) inv_std and per channel S1_c = sum_hw dy,
// S2_c = sum_hw dy xhat:
//   A = mean(dxhat) = 1/M sum_c gamma_c S1_c,  B = mean(dxhat xhat) = 1/M sum_c gamma_c S2_c,
//   dx = inv_std (gamma_c dy - A - xhat B) = a_c dy + b (x - mu) + d,
//   a_c = gamma_c inv_std, b = -inv_std^2 B, d = -inv_std A;
// then dgamma_c += sum_n S2_c, dbeta_c += sum_n S1_c.
void GroupNorm::backward_fast(const Tensor& dy) {
  const Tensor& x = *x_;
  const int64_t N = x.n(), C = channels_, G = groups_, Cg = C / G, HW = x.h() * x.w();
  const double M = static_cast<double>(Cg * HW);
  sum_dy_.resize({N, C});
  sum_dy_xhat_.resize({N, C});
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t ng = 0; ng < N * G; ++ng) {
    const int64_t n = ng / G, g = ng % G;
    const float mu = mean_[ng], inv_std = inv_std_[ng];
    double A = 0, B = 0;
    for (int64_t c = 0; c < Cg; ++c) {
      const int64_t ch = g * Cg + c, off = (n * C + ch) * HW;
      const ConstArrayMap gr(dy.data() + off, HW);
      const double s1 = gr.sum();
      const double s2 = (gr * (ConstArrayMap(x.data() + off, HW) - mu)).sum() * inv_std;
      sum_dy_[n * C + ch] = static_cast<float>(s1);
      sum_dy_xhat_[n * C + ch] = static_cast<float>(s2);
      A += weight.value[ch] * s1;
      B += weight.value[ch] * s2;
    }
    A /= M;
    B /= M;
    const float b = static_cast<float>(-inv_std * inv_std * B);
    const float d = static_cast<float>(-inv_std * A);
    for (int64_t c = 0; c < Cg; ++c) {
      const int64_t ch = g * Cg + c, off = (n * C + ch) * HW;
      ArrayMap(dx_.data() + off, HW) =
          (weight.value[ch] * inv_std) * ConstArrayMap(dy.data() + off, HW) +
          b * (ConstArrayMap(x.data() + off, HW) - mu) + d;
    }
  }
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c) {
      weight.grad[c] += sum_dy_xhat_[n * C + c];
      bias.grad[c] += sum_dy_[n * C + c];
    }
}

}  // namespace cullnet::nn
