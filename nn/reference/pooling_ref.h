// Plain-loop references of MaxPool2d and GlobalAvgPool (see nn/layers/pooling.h),
// templated on the scalar type. x, dx: (N, C, H, W); max-pool y, dy: (N, C, Ho, Wo),
// Ho = (H + 2p - k) / s + 1 (floor), likewise Wo; global pool y, dy: (N, C, 1, 1).
// Sums accumulate in double, so that the float instantiation is an accurate yardstick.
#pragma once

#include <cstdint>
#include <limits>

namespace cullnet::nn::reference {

// y(n, c, oh, ow) = max over kh, kw < k of x(n, c, oh*s - p + kh, ow*s - p + kw), where
// cells outside the input count as -inf (PyTorch). argmax gets the flat index into x of
// the first maximum in scan order (kh outer, kw inner).
template <class T>
void maxpool2d_forward(const T* x, int64_t N, int64_t C, int64_t H, int64_t W, int64_t k, int64_t s,
                       int64_t p, int64_t Ho, int64_t Wo, T* y, int64_t* argmax) {
  for (int64_t nc = 0; nc < N * C; ++nc)
    for (int64_t oh = 0; oh < Ho; ++oh)
      for (int64_t ow = 0; ow < Wo; ++ow) {
        T best = -std::numeric_limits<T>::infinity();
        int64_t best_index = -1;
        for (int64_t kh = 0; kh < k; ++kh)
          for (int64_t kw = 0; kw < k; ++kw) {
            const int64_t ih = oh * s - p + kh, iw = ow * s - p + kw;
            if (ih < 0 || ih >= H || iw < 0 || iw >= W) continue;
            const int64_t i = (nc * H + ih) * W + iw;
            if (best_index < 0 || x[i] > best) {
              best = x[i];
              best_index = i;
            }
          }
        const int64_t o = (nc * Ho + oh) * Wo + ow;
        y[o] = best;
        argmax[o] = best_index;
      }
}

// dx = 0, then dx[argmax[o]] += dy[o] for every output o.
template <class T>
void maxpool2d_backward(const T* dy, const int64_t* argmax, int64_t x_numel, int64_t y_numel,
                        T* dx) {
  for (int64_t i = 0; i < x_numel; ++i) dx[i] = 0;
  for (int64_t o = 0; o < y_numel; ++o) dx[argmax[o]] += dy[o];
}

// y(n, c) = 1/HW sum_{h, w} x(n, c, h, w)
template <class T>
void global_avg_pool_forward(const T* x, int64_t NC, int64_t HW, T* y) {
  for (int64_t nc = 0; nc < NC; ++nc) {
    double sum = 0;
    for (int64_t i = 0; i < HW; ++i) sum += x[nc * HW + i];
    y[nc] = sum / static_cast<T>(HW);
  }
}

// dx(n, c, h, w) = dy(n, c) / HW
template <class T>
void global_avg_pool_backward(const T* dy, int64_t NC, int64_t HW, T* dx) {
  for (int64_t nc = 0; nc < NC; ++nc)
    for (int64_t i = 0; i < HW; ++i) dx[nc * HW + i] = dy[nc] / static_cast<T>(HW);
}

}  // namespace cullnet::nn::reference
