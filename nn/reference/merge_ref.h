// Plain-loop references of the two-input layers (see nn/layers/merge.h), templated on the
// scalar type.
#pragma once

#include <cstdint>

namespace cullnet::nn::reference {

// y = a + b, n elements of any shape. (Backward: da = db = dy.)
template <class T>
void add_forward(const T* a, const T* b, int64_t n, T* y) {
  for (int64_t i = 0; i < n; ++i) y[i] = a[i] + b[i];
}

// a: (N, Ca, H, W), b: (N, Cb, H, W) -> y: (N, Ca + Cb, H, W), HW = H*W.
template <class T>
void concat_forward(const T* a, const T* b, int64_t N, int64_t Ca, int64_t Cb, int64_t HW, T* y) {
  for (int64_t n = 0; n < N; ++n) {
    for (int64_t c = 0; c < Ca; ++c)
      for (int64_t i = 0; i < HW; ++i) y[(n * (Ca + Cb) + c) * HW + i] = a[(n * Ca + c) * HW + i];
    for (int64_t c = 0; c < Cb; ++c)
      for (int64_t i = 0; i < HW; ++i)
        y[(n * (Ca + Cb) + Ca + c) * HW + i] = b[(n * Cb + c) * HW + i];
  }
}

// da = dy's first Ca channels, db = the remaining Cb (both overwritten).
template <class T>
void concat_backward(const T* dy, int64_t N, int64_t Ca, int64_t Cb, int64_t HW, T* da, T* db) {
  for (int64_t n = 0; n < N; ++n) {
    for (int64_t c = 0; c < Ca; ++c)
      for (int64_t i = 0; i < HW; ++i) da[(n * Ca + c) * HW + i] = dy[(n * (Ca + Cb) + c) * HW + i];
    for (int64_t c = 0; c < Cb; ++c)
      for (int64_t i = 0; i < HW; ++i)
        db[(n * Cb + c) * HW + i] = dy[(n * (Ca + Cb) + Ca + c) * HW + i];
  }
}

}  // namespace cullnet::nn::reference
