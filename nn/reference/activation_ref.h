// Plain-loop references of the element-wise activations (see nn/layers/activation.h),
// templated on the scalar type. n elements of any shape; dx is overwritten.
#pragma once

#include <cmath>
#include <cstdint>

namespace cullnet::nn::reference {

// y = max(x, 0)
template <class T>
void relu_forward(const T* x, int64_t n, T* y) {
  for (int64_t i = 0; i < n; ++i) y[i] = x[i] > 0 ? x[i] : T(0);
}

// dx = dy where y > 0 (equivalently x > 0), else 0; the gradient at x = 0 is 0 as in PyTorch.
template <class T>
void relu_backward(const T* y, const T* dy, int64_t n, T* dx) {
  for (int64_t i = 0; i < n; ++i) dx[i] = y[i] > 0 ? dy[i] : T(0);
}

// y = x for x > 0, slope * x otherwise.
template <class T>
void leaky_relu_forward(const T* x, int64_t n, T slope, T* y) {
  for (int64_t i = 0; i < n; ++i) y[i] = x[i] > 0 ? x[i] : slope * x[i];
}

template <class T>
void leaky_relu_backward(const T* x, const T* dy, int64_t n, T slope, T* dx) {
  for (int64_t i = 0; i < n; ++i) dx[i] = x[i] > 0 ? dy[i] : slope * dy[i];
}

// y = 1 / (1 + exp(-x)), written so that exp never overflows.
template <class T>
void sigmoid_forward(const T* x, int64_t n, T* y) {
  for (int64_t i = 0; i < n; ++i) {
    if (x[i] >= 0) {
      y[i] = 1 / (1 + std::exp(-x[i]));
    } else {
      const T e = std::exp(x[i]);
      y[i] = e / (1 + e);
    }
  }
}

// dsigma/dx = sigma (1 - sigma)
template <class T>
void sigmoid_backward(const T* y, const T* dy, int64_t n, T* dx) {
  for (int64_t i = 0; i < n; ++i) dx[i] = dy[i] * y[i] * (1 - y[i]);
}

}  // namespace cullnet::nn::reference
