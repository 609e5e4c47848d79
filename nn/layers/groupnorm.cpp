#include "nn/layers/groupnorm.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <cmath>
#include <stdexcept>
#include <string>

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

std::string GroupNorm::name() const {
  return "GroupNorm(" + std::to_string(groups_) + ", " + std::to_string(channels_) + ")";
}

const Tensor& GroupNorm::forward(const Tensor& x) {
  return forward_impl(x, nullptr);
}

const Tensor& GroupNorm::forward(const Tensor& x, const Tensor& residual) {
  return forward_impl(x, &residual);
}

const Tensor& GroupNorm::forward_impl(const Tensor& x, const Tensor* residual) {
  if (x.rank() != 4 || x.c() != channels_)  // message built only on failure: no allocation
    throw ShapeError(name() + " input: expected (N, " + std::to_string(channels_) +
                     ", H, W), got " + x.shape().str());
  if (residual && residual->shape() != x.shape())
    require_same_shape(*residual, x, name() + " residual");
  x_ = &x;
  had_residual_ = residual != nullptr;
  have_dr_ = false;
  y_.resize(x.shape());
  mean_.resize({x.n(), groups_});
  inv_std_.resize({x.n(), groups_});
  if (use_reference_) {
    reference::groupnorm_forward(x.data(), x.n(), channels_, x.h() * x.w(), groups_,
                                 weight.value.data(), bias.value.data(), eps_, y_.data(),
                                 mean_.data(), inv_std_.data());
    if (residual || relu_)
      reference::groupnorm_epilogue_forward(residual ? residual->data() : nullptr, relu_,
                                            y_.numel(), y_.data());
  } else {
    forward_fast(x, residual);
  }
  return y_;
}

// Three phases in one parallel region, each split over threads in the same static way
// so that a thread's rows stay in its cache:
//   1. per row (n, c): a float mean m, then in a second pass (in L1) D = sum_hw (x - m) and
//      Q = sum_hw (x - m)^2; the row's mean is m_c = m + D / HW and its M2_c = Q - D^2 / HW
//      (the corrected two-pass algorithm: D recovers the float mean's rounding, which
//      matters where |mean| >> std);
//   2. per group (n, g): mu = mean_c m_c, M2 = sum_c [M2_c + HW (m_c - mu)^2] in double
//      (the exact pairwise combination of Chan, Golub & LeVeque), var = M2 / M;
//   3. per row: y = (x - mu) (gamma_c inv_std) + beta_c, + r, ReLU.
// The rows of group (n, g) are rows ng*Cg .. ng*Cg + Cg - 1 (C = G*Cg).
void GroupNorm::forward_fast(const Tensor& x, const Tensor* residual) {
  const int64_t N = x.n(), C = channels_, G = groups_, Cg = C / G, HW = x.h() * x.w();
  const double M = static_cast<double>(Cg * HW);
  row_a_.resize({N, C});
  row_b_.resize({N, C});
  row_c_.resize({N, C});
  const float* xd = x.data();
  const float* rd = residual ? residual->data() : nullptr;
  float* yd = y_.data();
  float* row_m = row_a_.data();
  float* row_d = row_b_.data();
  float* row_q = row_c_.data();
  const float* gamma = weight.value.data();
  const float* beta = bias.value.data();
  const bool relu = relu_;
  const float inv_hw = 1.f / static_cast<float>(HW);
#pragma omp parallel if (x.numel() >= kParallelMinElements)
  {
#pragma omp for schedule(static)
    for (int64_t row = 0; row < N * C; ++row) {
      const ConstArrayMap xr(xd + row * HW, HW);
      const float m = xr.sum() * inv_hw;
      const auto centred = xr - m;
      row_m[row] = m;
      row_d[row] = centred.sum();
      row_q[row] = centred.square().sum();
    }
#pragma omp for schedule(static)
    for (int64_t ng = 0; ng < N * G; ++ng) {
      const double hw = static_cast<double>(HW);
      auto row_mean = [&](int64_t row) { return row_m[row] + row_d[row] / hw; };
      double sum = 0;
      for (int64_t c = 0; c < Cg; ++c) sum += row_mean(ng * Cg + c);
      const double mu = sum / static_cast<double>(Cg);
      double m2 = 0;
      for (int64_t c = 0; c < Cg; ++c) {
        const int64_t row = ng * Cg + c;
        const double d = row_mean(row) - mu, D = row_d[row];
        m2 += std::max(0.0, row_q[row] - D * D / hw) + hw * d * d;
      }
      mean_[ng] = static_cast<float>(mu);
      inv_std_[ng] = static_cast<float>(1.0 / std::sqrt(m2 / M + eps_));
    }
#pragma omp for schedule(static)
    for (int64_t row = 0; row < N * C; ++row) {
      const int64_t ng = row / Cg, c = row % C;
      const float mu = mean_[ng], a = gamma[c] * inv_std_[ng], b = beta[c];
      const ConstArrayMap xr(xd + row * HW, HW);
      ArrayMap yr(yd + row * HW, HW);
      if (rd) {
        const ConstArrayMap rr(rd + row * HW, HW);
        if (relu)
          yr = ((xr - mu) * a + b + rr).cwiseMax(0.f);
        else
          yr = (xr - mu) * a + b + rr;
      } else if (relu) {
        yr = ((xr - mu) * a + b).cwiseMax(0.f);
      } else {
        yr = (xr - mu) * a + b;
      }
    }
  }
}

const Tensor& GroupNorm::backward(const Tensor& dy) {
  if (!x_) throw std::logic_error(name() + "::backward: called before forward");
  if (dy.shape() != x_->shape()) require_same_shape(dy, *x_, name() + "::backward dy");
  dx_.resize(dy.shape());
  if (had_residual_) dr_.resize(dy.shape());
  if (use_reference_) {
    // g: the epilogue's gradient, dL/d(GN(x)) (== dL/dr).
    const float* g = dy.data();
    if (had_residual_ || relu_) {
      Tensor& buf = had_residual_ ? dr_ : g_;
      buf.resize(dy.shape());
      reference::groupnorm_epilogue_backward(y_.data(), dy.data(), relu_, dy.numel(), buf.data());
      g = buf.data();
    }
    reference::groupnorm_backward(x_->data(), g, dy.n(), channels_, dy.h() * dy.w(), groups_,
                                  weight.value.data(), mean_.data(), inv_std_.data(), dx_.data(),
                                  weight.grad.data(), bias.grad.data());
  } else {
    backward_fast(dy);
  }
  have_dr_ = had_residual_;
  return dx_;
}

const Tensor& GroupNorm::residual_grad() const {
  if (!have_dr_)
    throw std::logic_error(name() + "::residual_grad: no backward after forward(x, residual)");
  return dr_;
}

// g = dy masked by y > 0 (relu) or dy; per (n, g), with xhat = (x - mu) inv_std and per
// row S1_c = sum_hw g, S2_c = sum_hw g xhat:
//   A = mean(dxhat) = 1/M sum_c gamma_c S1_c,  B = mean(dxhat xhat) = 1/M sum_c gamma_c S2_c,
//   dx = inv_std (gamma_c g - A - xhat B) = a_c g + b (x - mu) + d,
//   a_c = gamma_c inv_std, b = -inv_std^2 B, d = -inv_std A;
// then dgamma_c += sum_n S2_c, dbeta_c += sum_n S1_c.
// Phases as in forward_fast: rows (S1, S2, and g into dr_ when there is a residual), groups
// (b, d), then channels (dgamma, dbeta) beside rows (dx). Without a residual the mask is
// recomputed from y in the dx pass instead of storing g.
void GroupNorm::backward_fast(const Tensor& dy) {
  const Tensor& x = *x_;
  const int64_t N = x.n(), C = channels_, G = groups_, Cg = C / G, HW = x.h() * x.w();
  const double M = static_cast<double>(Cg * HW);
  row_a_.resize({N, C});
  row_b_.resize({N, C});
  coef_b_.resize({N, G});
  coef_d_.resize({N, G});
  const float* xd = x.data();
  const float* dyd = dy.data();
  const float* yd = y_.data();
  float* gd = had_residual_ ? dr_.data() : nullptr;  // g, stored
  float* dxd = dx_.data();
  float* s1 = row_a_.data();
  float* s2 = row_b_.data();
  const float* gamma = weight.value.data();
  float* dgamma = weight.grad.data();
  float* dbeta = bias.grad.data();
  const bool relu = relu_;
#pragma omp parallel if (x.numel() >= kParallelMinElements)
  {
#pragma omp for schedule(static)
    for (int64_t row = 0; row < N * C; ++row) {
      const int64_t ng = row / Cg, off = row * HW;
      const float mu = mean_[ng];
      const ConstArrayMap d(dyd + off, HW), xr(xd + off, HW);
      float a, b;
      if (gd) {
        ArrayMap gr(gd + off, HW);
        if (relu)
          gr = (ConstArrayMap(yd + off, HW) > 0.f).select(d, 0.f);
        else
          gr = d;
        a = gr.sum();
        b = (gr * (xr - mu)).sum();
      } else if (relu) {
        const auto gr = (ConstArrayMap(yd + off, HW) > 0.f).select(d, 0.f);
        a = gr.sum();
        b = (gr * (xr - mu)).sum();
      } else {
        a = d.sum();
        b = (d * (xr - mu)).sum();
      }
      s1[row] = a;
      s2[row] = b * inv_std_[ng];
    }
#pragma omp for schedule(static)
    for (int64_t ng = 0; ng < N * G; ++ng) {
      const int64_t c0 = (ng % G) * Cg;
      double A = 0, B = 0;
      for (int64_t c = 0; c < Cg; ++c) {
        A += static_cast<double>(gamma[c0 + c]) * s1[ng * Cg + c];
        B += static_cast<double>(gamma[c0 + c]) * s2[ng * Cg + c];
      }
      const double inv_std = inv_std_[ng];
      coef_b_[ng] = static_cast<float>(-inv_std * inv_std * B / M);
      coef_d_[ng] = static_cast<float>(-inv_std * A / M);
    }
    // dgamma / dbeta read s1, s2 only: no barrier before the dx pass.
#pragma omp for schedule(static) nowait
    for (int64_t c = 0; c < C; ++c) {
      double sg = 0, sb = 0;
      for (int64_t n = 0; n < N; ++n) {
        sg += s2[n * C + c];
        sb += s1[n * C + c];
      }
      dgamma[c] += static_cast<float>(sg);
      dbeta[c] += static_cast<float>(sb);
    }
#pragma omp for schedule(static)
    for (int64_t row = 0; row < N * C; ++row) {
      const int64_t ng = row / Cg, c = row % C, off = row * HW;
      const float mu = mean_[ng], a = gamma[c] * inv_std_[ng], b = coef_b_[ng], d = coef_d_[ng];
      const ConstArrayMap xr(xd + off, HW);
      ArrayMap dxr(dxd + off, HW);
      if (gd)
        dxr = a * ConstArrayMap(gd + off, HW) + b * (xr - mu) + d;
      else if (relu)
        dxr = a * (ConstArrayMap(yd + off, HW) > 0.f).select(ConstArrayMap(dyd + off, HW), 0.f) +
              b * (xr - mu) + d;
      else
        dxr = a * ConstArrayMap(dyd + off, HW) + b * (xr - mu) + d;
    }
  }
}

}  // namespace cullnet::nn
