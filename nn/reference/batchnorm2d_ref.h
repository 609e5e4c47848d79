// Plain-loop reference of BatchNorm2d (see nn/layers/batchnorm2d.h), templated on the
// scalar type: float for the layer's reference mode, double for gradient checks.
// x, y, dy, dx: (N, C, H, W) with HW = H*W; per-channel vectors: (C).
// Ioffe & Szegedy 2015, Algorithm 1 (forward) and its backward pass:
//   mu_c = 1/M sum x,  var_c = 1/M sum (x - mu_c)^2  (biased, M = N*H*W)
//   xhat = (x - mu_c) / sqrt(var_c + eps),  y = gamma_c xhat + beta_c
// Sums accumulate in double, so that the float instantiation is an accurate yardstick.
#pragma once

#include <cmath>
#include <cstdint>

namespace cullnet::nn::reference {

// Training forward: batch statistics. Writes y, mean (C) and the biased var (C).
template <class T>
void batchnorm2d_forward_train(const T* x, int64_t N, int64_t C, int64_t HW, const T* gamma,
                               const T* beta, T eps, T* y, T* mean, T* var) {
  const T M = static_cast<T>(N * HW);
  for (int64_t c = 0; c < C; ++c) {
    double sum = 0;
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) sum += x[(n * C + c) * HW + i];
    const T mu = sum / M;
    double sq = 0;
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) {
        const T d = x[(n * C + c) * HW + i] - mu;
        sq += d * d;
      }
    const T v = sq / M;
    const T inv_std = 1 / std::sqrt(v + eps);
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) {
        const int64_t k = (n * C + c) * HW + i;
        y[k] = gamma[c] * (x[k] - mu) * inv_std + beta[c];
      }
    mean[c] = mu;
    var[c] = v;
  }
}

// Inference forward: the given (running) statistics.
template <class T>
void batchnorm2d_forward_infer(const T* x, int64_t N, int64_t C, int64_t HW, const T* gamma,
                               const T* beta, const T* mean, const T* var, T eps, T* y) {
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c) {
      const T inv_std = 1 / std::sqrt(var[c] + eps);
      for (int64_t i = 0; i < HW; ++i) {
        const int64_t k = (n * C + c) * HW + i;
        y[k] = gamma[c] * (x[k] - mean[c]) * inv_std + beta[c];
      }
    }
}

// Backward. With `batch_stats` (training) mean/var are functions of x and
//   dx = inv_std (dxhat - mean(dxhat) - xhat mean(dxhat xhat)),  dxhat = gamma_c dy;
// without (inference) they are constants and dx = inv_std dxhat.
// Always: dgamma_c += sum dy xhat, dbeta_c += sum dy. dx is overwritten.
template <class T>
void batchnorm2d_backward(const T* x, const T* dy, int64_t N, int64_t C, int64_t HW, const T* gamma,
                          const T* mean, const T* var, T eps, bool batch_stats, T* dx, T* dgamma,
                          T* dbeta) {
  const T M = static_cast<T>(N * HW);
  for (int64_t c = 0; c < C; ++c) {
    const T inv_std = 1 / std::sqrt(var[c] + eps);
    double sum_dxhat = 0, sum_dxhat_xhat = 0, sum_dy = 0, sum_dy_xhat = 0;
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) {
        const int64_t k = (n * C + c) * HW + i;
        const T xhat = (x[k] - mean[c]) * inv_std;
        sum_dy += dy[k];
        sum_dy_xhat += dy[k] * xhat;
        sum_dxhat += gamma[c] * dy[k];
        sum_dxhat_xhat += gamma[c] * dy[k] * xhat;
      }
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) {
        const int64_t k = (n * C + c) * HW + i;
        const T xhat = (x[k] - mean[c]) * inv_std;
        const T dxhat = gamma[c] * dy[k];
        dx[k] = batch_stats ? inv_std * (dxhat - sum_dxhat / M - xhat * sum_dxhat_xhat / M)
                            : inv_std * dxhat;
      }
    dgamma[c] += sum_dy_xhat;
    dbeta[c] += sum_dy;
  }
}

}  // namespace cullnet::nn::reference
