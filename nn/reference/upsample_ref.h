// Plain-loop reference of nearest 2x upsampling (see nn/layers/upsample.h), templated on
// the scalar type. x, dx: (N, C, H, W); y, dy: (N, C, 2H, 2W).
#pragma once

#include <cstdint>

namespace cullnet::nn::reference {

// y(nc, i, j) = x(nc, i/2, j/2)
template <class T>
void upsample2x_forward(const T* x, int64_t NC, int64_t H, int64_t W, T* y) {
  for (int64_t nc = 0; nc < NC; ++nc)
    for (int64_t i = 0; i < 2 * H; ++i)
      for (int64_t j = 0; j < 2 * W; ++j)
        y[(nc * 2 * H + i) * 2 * W + j] = x[(nc * H + i / 2) * W + j / 2];
}

// dx(nc, h, w) = sum of the 2x2 block dy(nc, 2h..2h+1, 2w..2w+1)  (overwritten)
template <class T>
void upsample2x_backward(const T* dy, int64_t NC, int64_t H, int64_t W, T* dx) {
  for (int64_t i = 0; i < NC * H * W; ++i) dx[i] = 0;
  for (int64_t nc = 0; nc < NC; ++nc)
    for (int64_t i = 0; i < 2 * H; ++i)
      for (int64_t j = 0; j < 2 * W; ++j)
        dx[(nc * H + i / 2) * W + j / 2] += dy[(nc * 2 * H + i) * 2 * W + j];
}

}  // namespace cullnet::nn::reference
