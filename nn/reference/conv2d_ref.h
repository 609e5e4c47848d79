// Reference 2-D convolution: plain nested loops, templated on the scalar type so tests
// can run it in double for finite differences. Simple enough to check by eye; every
// fast conv kernel is tested against it.
//
// clang-format off
//   forward:          y(n,co,oh,ow)    = b(co) + sum_{ci,kh,kw} W(co,ci,kh,kw) x(n,ci,oh s-p+kh,ow s-p+kw)
//   backward-data:    dx(n,ci,ih,iw)   = sum over (co,kh,kw,oh,ow) with ih = oh s-p+kh, iw = ow s-p+kw
//                                        of W(co,ci,kh,kw) dy(n,co,oh,ow)
//   backward-weights: dW(co,ci,kh,kw) += sum_{n,oh,ow} dy(n,co,oh,ow) x(n,ci,oh s-p+kh,ow s-p+kw)
//   backward-bias:    db(co)          += sum_{n,oh,ow} dy(n,co,oh,ow)
// clang-format on
// Shapes: x (N, Cin, H, W), W (Cout, Cin, k, k), b (Cout), y and dy (N, Cout, Ho, Wo).
#pragma once

#include <cstdint>

#include "nn/kernels/conv_geometry.h"

namespace cullnet::nn::reference {

namespace detail {
inline bool inside(int64_t i, int64_t n) {
  return i >= 0 && i < n;
}
}  // namespace detail

// y is overwritten; b may be null (no bias).
template <class T>
void conv2d_forward(const ConvGeometry& g, const T* x, const T* w, const T* b, T* y) {
  for (int64_t n = 0; n < g.N; ++n)
    for (int64_t co = 0; co < g.Cout; ++co)
      for (int64_t oh = 0; oh < g.Ho; ++oh)
        for (int64_t ow = 0; ow < g.Wo; ++ow) {
          T acc = b ? b[co] : T(0);
          for (int64_t ci = 0; ci < g.Cin; ++ci)
            for (int64_t kh = 0; kh < g.k; ++kh)
              for (int64_t kw = 0; kw < g.k; ++kw) {
                const int64_t ih = oh * g.stride - g.pad + kh;
                const int64_t iw = ow * g.stride - g.pad + kw;
                if (!detail::inside(ih, g.H) || !detail::inside(iw, g.W)) continue;
                acc += w[((co * g.Cin + ci) * g.k + kh) * g.k + kw] *
                       x[((n * g.Cin + ci) * g.H + ih) * g.W + iw];
              }
          y[((n * g.Cout + co) * g.Ho + oh) * g.Wo + ow] = acc;
        }
}

// dx is overwritten.
template <class T>
void conv2d_backward_data(const ConvGeometry& g, const T* dy, const T* w, T* dx) {
  for (int64_t i = 0; i < g.N * g.Cin * g.H * g.W; ++i) dx[i] = T(0);
  for (int64_t n = 0; n < g.N; ++n)
    for (int64_t co = 0; co < g.Cout; ++co)
      for (int64_t oh = 0; oh < g.Ho; ++oh)
        for (int64_t ow = 0; ow < g.Wo; ++ow) {
          const T d = dy[((n * g.Cout + co) * g.Ho + oh) * g.Wo + ow];
          for (int64_t ci = 0; ci < g.Cin; ++ci)
            for (int64_t kh = 0; kh < g.k; ++kh)
              for (int64_t kw = 0; kw < g.k; ++kw) {
                const int64_t ih = oh * g.stride - g.pad + kh;
                const int64_t iw = ow * g.stride - g.pad + kw;
                if (!detail::inside(ih, g.H) || !detail::inside(iw, g.W)) continue;
                dx[((n * g.Cin + ci) * g.H + ih) * g.W + iw] +=
                    w[((co * g.Cin + ci) * g.k + kh) * g.k + kw] * d;
              }
        }
}

// dw is accumulated into.
template <class T>
void conv2d_backward_weights(const ConvGeometry& g, const T* x, const T* dy, T* dw) {
  for (int64_t co = 0; co < g.Cout; ++co)
    for (int64_t ci = 0; ci < g.Cin; ++ci)
      for (int64_t kh = 0; kh < g.k; ++kh)
        for (int64_t kw = 0; kw < g.k; ++kw) {
          T acc = T(0);
          for (int64_t n = 0; n < g.N; ++n)
            for (int64_t oh = 0; oh < g.Ho; ++oh)
              for (int64_t ow = 0; ow < g.Wo; ++ow) {
                const int64_t ih = oh * g.stride - g.pad + kh;
                const int64_t iw = ow * g.stride - g.pad + kw;
                if (!detail::inside(ih, g.H) || !detail::inside(iw, g.W)) continue;
                acc += dy[((n * g.Cout + co) * g.Ho + oh) * g.Wo + ow] *
                       x[((n * g.Cin + ci) * g.H + ih) * g.W + iw];
              }
          dw[((co * g.Cin + ci) * g.k + kh) * g.k + kw] += acc;
        }
}

// db is accumulated into.
template <class T>
void conv2d_backward_bias(const ConvGeometry& g, const T* dy, T* db) {
  for (int64_t co = 0; co < g.Cout; ++co) {
    T acc = T(0);
    for (int64_t n = 0; n < g.N; ++n)
      for (int64_t p = 0; p < g.P(); ++p) acc += dy[(n * g.Cout + co) * g.P() + p];
    db[co] += acc;
  }
}

}  // namespace cullnet::nn::reference
