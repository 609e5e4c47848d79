// Plain-loop reference of GroupNorm (see nn/layers/groupnorm.h), templated on the scalar
// type: float for the layer's reference mode, double for gradient checks.
// x, y, dy, dx: (N, C, H, W) with HW = H*W; gamma, beta: (C); mean, inv_std: (N, G).
// Wu & He 2018, eq. (1)-(3): for sample n and group g (channels g*C/G .. (g+1)*C/G - 1),
//   mu = 1/M sum x,  var = 1/M sum (x - mu)^2  (M = C/G*H*W),
//   xhat = (x - mu) / sqrt(var + eps),  y = gamma_c xhat + beta_c.
// Sums accumulate in double, so that the float instantiation is an accurate yardstick.
// The fused epilogue (GroupNorm::set_relu, forward(x, r)) is groupnorm_forward followed
// by groupnorm_epilogue_forward; its backward is groupnorm_epilogue_backward followed by
// groupnorm_backward on the masked dy.
#pragma once

#include <cmath>
#include <cstdint>

namespace cullnet::nn::reference {

template <class T>
void groupnorm_forward(const T* x, int64_t N, int64_t C, int64_t HW, int64_t G, const T* gamma,
                       const T* beta, T eps, T* y, T* mean, T* inv_std) {
  const int64_t Cg = C / G;
  const T M = static_cast<T>(Cg * HW);
  for (int64_t n = 0; n < N; ++n)
    for (int64_t g = 0; g < G; ++g) {
      double sum = 0;
      for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c)
        for (int64_t i = 0; i < HW; ++i) sum += x[(n * C + c) * HW + i];
      const T mu = sum / M;
      double sq = 0;
      for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c)
        for (int64_t i = 0; i < HW; ++i) {
          const T d = x[(n * C + c) * HW + i] - mu;
          sq += d * d;
        }
      const T rstd = 1 / std::sqrt(sq / M + eps);
      for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c)
        for (int64_t i = 0; i < HW; ++i) {
          const int64_t k = (n * C + c) * HW + i;
          y[k] = gamma[c] * (x[k] - mu) * rstd + beta[c];
        }
      mean[n * G + g] = mu;
      inv_std[n * G + g] = rstd;
    }
}

// dx = inv_std (dxhat - mean(dxhat) - xhat mean(dxhat xhat)) over the group, with
// dxhat = gamma_c dy; dgamma_c += sum_{n,hw} dy xhat, dbeta_c += sum_{n,hw} dy.
// dx is overwritten.
template <class T>
void groupnorm_backward(const T* x, const T* dy, int64_t N, int64_t C, int64_t HW, int64_t G,
                        const T* gamma, const T* mean, const T* inv_std, T* dx, T* dgamma,
                        T* dbeta) {
  const int64_t Cg = C / G;
  const T M = static_cast<T>(Cg * HW);
  for (int64_t n = 0; n < N; ++n)
    for (int64_t g = 0; g < G; ++g) {
      const T mu = mean[n * G + g], rstd = inv_std[n * G + g];
      double sum_dxhat = 0, sum_dxhat_xhat = 0;
      for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c) {
        double sum_dy = 0, sum_dy_xhat = 0;
        for (int64_t i = 0; i < HW; ++i) {
          const int64_t k = (n * C + c) * HW + i;
          const T xhat = (x[k] - mu) * rstd;
          sum_dy += dy[k];
          sum_dy_xhat += dy[k] * xhat;
        }
        sum_dxhat += gamma[c] * sum_dy;
        sum_dxhat_xhat += gamma[c] * sum_dy_xhat;
        dgamma[c] += sum_dy_xhat;
        dbeta[c] += sum_dy;
      }
      for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c)
        for (int64_t i = 0; i < HW; ++i) {
          const int64_t k = (n * C + c) * HW + i;
          const T xhat = (x[k] - mu) * rstd;
          dx[k] = rstd * (gamma[c] * dy[k] - sum_dxhat / M - xhat * sum_dxhat_xhat / M);
        }
    }
}

// Fused epilogue, in place on y = GN(x): y = ReLU(y + r) (relu), or y + r; r may be null
// (no residual). n elements of (N, C, H, W).
template <class T>
void groupnorm_epilogue_forward(const T* r, bool relu, int64_t n, T* y) {
  for (int64_t i = 0; i < n; ++i) {
    const T z = r ? y[i] + r[i] : y[i];
    y[i] = relu && !(z > 0) ? T(0) : z;
  }
}

// g = dy where y > 0, else 0 (relu; y is the epilogue's output, the gradient at 0 is 0 as
// in PyTorch), or g = dy (no relu). g is both dL/dr and the dy of groupnorm_backward.
template <class T>
void groupnorm_epilogue_backward(const T* y, const T* dy, bool relu, int64_t n, T* g) {
  for (int64_t i = 0; i < n; ++i) g[i] = relu && !(y[i] > 0) ? T(0) : dy[i];
}

}  // namespace cullnet::nn::reference
