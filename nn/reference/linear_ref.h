// Plain-loop reference of Linear (see nn/layers/linear.h), templated on the scalar type.
// x, dx: (N, F_in); W, dW: (F_out, F_in); b, db: (F_out) or null; y, dy: (N, F_out).
// Sums accumulate in double, so that the float instantiation is an accurate yardstick.
#pragma once

#include <cstdint>

namespace cullnet::nn::reference {

// y(n, o) = b(o) + sum_i W(o, i) x(n, i)
template <class T>
void linear_forward(const T* x, int64_t N, int64_t F_in, int64_t F_out, const T* W, const T* b,
                    T* y) {
  for (int64_t n = 0; n < N; ++n)
    for (int64_t o = 0; o < F_out; ++o) {
      double sum = b ? b[o] : T(0);
      for (int64_t i = 0; i < F_in; ++i) sum += W[o * F_in + i] * x[n * F_in + i];
      y[n * F_out + o] = sum;
    }
}

// dx(n, i) = sum_o dy(n, o) W(o, i)  (overwritten)
// dW(o, i) += sum_n dy(n, o) x(n, i),  db(o) += sum_n dy(n, o)
template <class T>
void linear_backward(const T* x, const T* dy, int64_t N, int64_t F_in, int64_t F_out, const T* W,
                     T* dx, T* dW, T* db) {
  for (int64_t n = 0; n < N; ++n)
    for (int64_t i = 0; i < F_in; ++i) {
      double sum = 0;
      for (int64_t o = 0; o < F_out; ++o) sum += dy[n * F_out + o] * W[o * F_in + i];
      dx[n * F_in + i] = sum;
    }
  for (int64_t o = 0; o < F_out; ++o)
    for (int64_t i = 0; i < F_in; ++i) {
      double sum = 0;
      for (int64_t n = 0; n < N; ++n) sum += dy[n * F_out + o] * x[n * F_in + i];
      dW[o * F_in + i] += sum;
    }
  if (db)
    for (int64_t o = 0; o < F_out; ++o)
      for (int64_t n = 0; n < N; ++n) db[o] += dy[n * F_out + o];
}

}  // namespace cullnet::nn::reference
