#include "nn/layers/groupnorm.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <algorithm>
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

// Work split (forward and backward): a thread takes whole groups (n, g) when there are
// enough of them to balance the threads (use_group_blocks), so that a group's Cg*HW values
// stay in its L2 cache between the statistics and the output pass. Otherwise (few
// samples and groups) the passes are split over the N*C rows (n, c), with a barrier
// between them. The rows of group (n, g) are rows ng*Cg .. ng*Cg + Cg - 1 (C = G*Cg).
namespace {

bool use_group_blocks(int64_t groups_total, bool parallel) {
  const int64_t threads = parallel ? omp_get_max_threads() : 1;
  return groups_total % threads == 0 || groups_total >= 4 * threads;
}

// Sums of a piece of at most kPieceLength values (it stays in L1 between the two passes):
// its float mean m, then D = sum (x - m) and Q = sum (x - m)^2. The corrected two-pass
// algorithm: the piece's mean is m + D / len and its M2 = sum (x - mean)^2 = Q - D^2 / len
// (D recovers the rounding of m, which matters where |mean| >> std).
constexpr int64_t kPieceLength = 4096;

struct PieceSums {
  float m, d, q;
};

PieceSums piece_sums(const float* p, int64_t len) {
  const ConstArrayMap x(p, len);
  const float m = x.sum() / static_cast<float>(len);
  const auto centred = x - m;
  return {m, centred.sum(), centred.square().sum()};
}

// Count, mean and M2 = sum (x - mean)^2 of a set of values, in double; add() merges in
// another set's (the pairwise update of Chan, Golub & LeVeque 1979).
struct Moments {
  double n = 0, mean = 0, m2 = 0;

  void add(const PieceSums& s, int64_t len) {
    const double nb = static_cast<double>(len), d = s.d;
    const double mean_b = s.m + d / nb, m2_b = std::max(0.0, s.q - d * d / nb);
    const double total = n + nb, delta = mean_b - mean;
    mean += delta * nb / total;
    m2 += m2_b + delta * delta * n * nb / total;
    n = total;
  }
};

}  // namespace

// Forward, per group (n, g):
//   1. statistics: mu and var = M2 / M (M = Cg*HW) from the moments of its pieces, merged
//      in double; a piece is a row (n, c) in the row split, else up to kPieceLength values
//      of the group's contiguous block;
//   2. per row: y = (x - mu) (gamma_c inv_std) + beta_c, + r, ReLU.
void GroupNorm::forward_fast(const Tensor& x, const Tensor* residual) {
  const int64_t N = x.n(), C = channels_, G = groups_, Cg = C / G, HW = x.h() * x.w();
  const float* xd = x.data();
  const float* rd = residual ? residual->data() : nullptr;
  float* yd = y_.data();
  float* mean = mean_.data();
  float* inv_std = inv_std_.data();
  const float* gamma = weight.value.data();
  const float* beta = bias.value.data();
  const bool relu = relu_;
  const double eps = eps_;

  auto set_statistics = [=](int64_t ng, const Moments& s) {
    mean[ng] = static_cast<float>(s.mean);
    inv_std[ng] = static_cast<float>(1.0 / std::sqrt(s.m2 / s.n + eps));
  };
  // Row k of group ng.
  auto output_row = [=](int64_t ng, int64_t k) {
    const int64_t c = (ng % G) * Cg + k, off = (ng * Cg + k) * HW;
    const float mu = mean[ng], a = gamma[c] * inv_std[ng], b = beta[c];
    const ConstArrayMap xr(xd + off, HW);
    ArrayMap yr(yd + off, HW);
    if (rd) {
      const ConstArrayMap rr(rd + off, HW);
      if (relu)
        yr = ((xr - mu) * a + b + rr).cwiseMax(0.f);
      else
        yr = (xr - mu) * a + b + rr;
    } else if (relu) {
      yr = ((xr - mu) * a + b).cwiseMax(0.f);
    } else {
      yr = (xr - mu) * a + b;
    }
  };

  const bool parallel = x.numel() >= kParallelMinElements;
  if (use_group_blocks(N * G, parallel)) {
    const int64_t L = Cg * HW;
#pragma omp parallel for schedule(static) if (parallel)
    for (int64_t ng = 0; ng < N * G; ++ng) {
      Moments s;
      for (int64_t p = 0; p < L; p += kPieceLength) {
        const int64_t len = std::min(kPieceLength, L - p);
        s.add(piece_sums(xd + ng * L + p, len), len);
      }
      set_statistics(ng, s);
      for (int64_t k = 0; k < Cg; ++k) output_row(ng, k);
    }
    return;
  }
  row_sums_.resize({3, N * C});
  float* row_m = row_sums_.data();
  float* row_d = row_m + N * C;
  float* row_q = row_d + N * C;
#pragma omp parallel if (parallel)
  {
#pragma omp for schedule(static)
    for (int64_t row = 0; row < N * C; ++row) {
      const PieceSums p = piece_sums(xd + row * HW, HW);
      row_m[row] = p.m;
      row_d[row] = p.d;
      row_q[row] = p.q;
    }
#pragma omp for schedule(static)
    for (int64_t ng = 0; ng < N * G; ++ng) {
      Moments s;
      for (int64_t row = ng * Cg; row < (ng + 1) * Cg; ++row)
        s.add({row_m[row], row_d[row], row_q[row]}, HW);
      set_statistics(ng, s);
    }
#pragma omp for schedule(static)
    for (int64_t row = 0; row < N * C; ++row) output_row(row / Cg, row % Cg);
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
// then dgamma_c += sum_n S2_c, dbeta_c += sum_n S1_c (after the rows, in double).
// Passes per group as in forward_fast: rows (S1, S2, and g into dr_ when there is a
// residual), the group's b and d, rows (dx). Without a residual the mask is recomputed from
// y in the dx pass instead of storing g.
void GroupNorm::backward_fast(const Tensor& dy) {
  const Tensor& x = *x_;
  const int64_t N = x.n(), C = channels_, G = groups_, Cg = C / G, HW = x.h() * x.w();
  const double M = static_cast<double>(Cg * HW);
  row_sums_.resize({2, N * C});
  coef_.resize({2, N * G});
  const float* xd = x.data();
  const float* dyd = dy.data();
  const float* yd = y_.data();
  float* gd = had_residual_ ? dr_.data() : nullptr;  // g, stored
  float* dxd = dx_.data();
  float* s1 = row_sums_.data();  // (N, C)
  float* s2 = s1 + N * C;
  float* coef_b = coef_.data();  // (N, G)
  float* coef_d = coef_b + N * G;
  const float* mean = mean_.data();
  const float* inv_std = inv_std_.data();
  const float* gamma = weight.value.data();
  float* dgamma = weight.grad.data();
  float* dbeta = bias.grad.data();
  const bool relu = relu_;

  // Plain loops: `#pragma omp simd` turns the masks into AVX-512 masked moves (Eigen 3.4's
  // select() has no vector path). Row k of group ng.
  auto row_sums = [=](int64_t ng, int64_t k) {
    const int64_t row = ng * Cg + k, off = row * HW;
    const float mu = mean[ng];
    const float *d = dyd + off, *xr = xd + off, *yr = yd + off;
    float a = 0, b = 0;
    if (gd && relu) {
      float* gr = gd + off;
#pragma omp simd reduction(+ : a, b)
      for (int64_t i = 0; i < HW; ++i) {
        const float g = yr[i] > 0.f ? d[i] : 0.f;
        gr[i] = g;
        a += g;
        b += g * (xr[i] - mu);
      }
    } else if (gd) {
      float* gr = gd + off;
#pragma omp simd reduction(+ : a, b)
      for (int64_t i = 0; i < HW; ++i) {
        gr[i] = d[i];
        a += d[i];
        b += d[i] * (xr[i] - mu);
      }
    } else if (relu) {
#pragma omp simd reduction(+ : a, b)
      for (int64_t i = 0; i < HW; ++i) {
        const float g = yr[i] > 0.f ? d[i] : 0.f;
        a += g;
        b += g * (xr[i] - mu);
      }
    } else {  // no mask: Eigen's reductions (several accumulators)
      const ConstArrayMap dm(d, HW);
      a = dm.sum();
      b = (dm * (ConstArrayMap(xr, HW) - mu)).sum();
    }
    s1[row] = a;
    s2[row] = b * inv_std[ng];
  };
  auto group_coefficients = [=](int64_t ng) {
    const int64_t c0 = (ng % G) * Cg;
    double A = 0, B = 0;
    for (int64_t k = 0; k < Cg; ++k) {
      A += static_cast<double>(gamma[c0 + k]) * s1[ng * Cg + k];
      B += static_cast<double>(gamma[c0 + k]) * s2[ng * Cg + k];
    }
    const double rstd = inv_std[ng];
    coef_b[ng] = static_cast<float>(-rstd * rstd * B / M);
    coef_d[ng] = static_cast<float>(-rstd * A / M);
  };
  auto dx_row = [=](int64_t ng, int64_t k) {
    const int64_t c = (ng % G) * Cg + k, off = (ng * Cg + k) * HW;
    const float mu = mean[ng], a = gamma[c] * inv_std[ng], b = coef_b[ng], d = coef_d[ng];
    const float *xr = xd + off, *yr = yd + off, *dr = dyd + off;
    float* dxr = dxd + off;
    if (gd) {
      const float* gr = gd + off;
#pragma omp simd
      for (int64_t i = 0; i < HW; ++i) dxr[i] = a * gr[i] + b * (xr[i] - mu) + d;
    } else if (relu) {
#pragma omp simd
      for (int64_t i = 0; i < HW; ++i)
        dxr[i] = a * (yr[i] > 0.f ? dr[i] : 0.f) + b * (xr[i] - mu) + d;
    } else {
#pragma omp simd
      for (int64_t i = 0; i < HW; ++i) dxr[i] = a * dr[i] + b * (xr[i] - mu) + d;
    }
  };
  // dgamma_c, dbeta_c: sums over the samples in a fixed order (reproducible).
  auto parameter_grads = [=](int64_t c) {
    double sg = 0, sb = 0;
    for (int64_t n = 0; n < N; ++n) {
      sg += s2[n * C + c];
      sb += s1[n * C + c];
    }
    dgamma[c] += static_cast<float>(sg);
    dbeta[c] += static_cast<float>(sb);
  };

  const bool parallel = x.numel() >= kParallelMinElements;
  const bool blocks = use_group_blocks(N * G, parallel);
#pragma omp parallel if (parallel)
  {
    if (blocks) {
#pragma omp for schedule(static)
      for (int64_t ng = 0; ng < N * G; ++ng) {
        for (int64_t k = 0; k < Cg; ++k) row_sums(ng, k);
        group_coefficients(ng);
        for (int64_t k = 0; k < Cg; ++k) dx_row(ng, k);
      }
    } else {
#pragma omp for schedule(static)
      for (int64_t row = 0; row < N * C; ++row) row_sums(row / Cg, row % Cg);
#pragma omp for schedule(static)
      for (int64_t ng = 0; ng < N * G; ++ng) group_coefficients(ng);
#pragma omp for schedule(static) nowait
      for (int64_t row = 0; row < N * C; ++row) dx_row(row / Cg, row % Cg);
    }
#pragma omp for schedule(static)
    for (int64_t c = 0; c < C; ++c) parameter_grads(c);
  }
}

}  // namespace cullnet::nn
