#include "nn/layers/upsample.h"

#include <algorithm>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/reference/upsample_ref.h"

namespace cullnet::nn {

using detail::kParallelMinElements;

const Tensor& Upsample2x::forward(const Tensor& x) {
  if (x.rank() != 4) require_rank(x, 4, "Upsample2x input");
  x_shape_ = x.shape();
  const int64_t NC = x.n() * x.c(), H = x.h(), W = x.w();
  y_.resize({x.n(), x.c(), 2 * H, 2 * W});
  if (use_reference_) {
    reference::upsample2x_forward(x.data(), NC, H, W, y_.data());
    return y_;
  }
#pragma omp parallel for schedule(static) if (y_.numel() >= kParallelMinElements)
  for (int64_t nc = 0; nc < NC; ++nc)
    for (int64_t h = 0; h < H; ++h) {
      const float* xr = x.data() + (nc * H + h) * W;
      float* even = y_.data() + (nc * 2 * H + 2 * h) * 2 * W;  // output row 2h
      for (int64_t w = 0; w < W; ++w) even[2 * w] = even[2 * w + 1] = xr[w];
      std::copy(even, even + 2 * W, even + 2 * W);  // output row 2h + 1
    }
  return y_;
}

const Tensor& Upsample2x::backward(const Tensor& dy) {
  if (x_shape_.rank() == 0) throw std::logic_error("Upsample2x::backward: called before forward");
  if (dy.shape() != y_.shape()) require_shape(dy, y_.shape(), "Upsample2x::backward dy");
  dx_.resize(x_shape_);
  const int64_t NC = x_shape_[0] * x_shape_[1], H = x_shape_[2], W = x_shape_[3];
  if (use_reference_) {
    reference::upsample2x_backward(dy.data(), NC, H, W, dx_.data());
    return dx_;
  }
#pragma omp parallel for schedule(static) if (dy.numel() >= kParallelMinElements)
  for (int64_t nc = 0; nc < NC; ++nc)
    for (int64_t h = 0; h < H; ++h) {
      const float* even = dy.data() + (nc * 2 * H + 2 * h) * 2 * W;
      const float* odd = even + 2 * W;
      float* dxr = dx_.data() + (nc * H + h) * W;
      for (int64_t w = 0; w < W; ++w)
        dxr[w] = (even[2 * w] + even[2 * w + 1]) + (odd[2 * w] + odd[2 * w + 1]);
    }
  return dx_;
}

}  // namespace cullnet::nn
