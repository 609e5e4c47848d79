#include "nn/layers/pooling.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <algorithm>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/reference/pooling_ref.h"

namespace cullnet::nn {

namespace {

using detail::kParallelMinElements;

std::string maxpool_name(int64_t k, int64_t s, int64_t p) {
  return "MaxPool2d(" + std::to_string(k) + ", " + std::to_string(s) + ", " + std::to_string(p) +
         ")";
}

}  // namespace

MaxPool2d::MaxPool2d(int64_t kernel, int64_t stride, int64_t padding)
    : kernel_(kernel), stride_(stride), padding_(padding) {
  if (kernel < 1 || stride < 1 || padding < 0 || padding > kernel / 2)
    throw std::invalid_argument(maxpool_name(kernel, stride, padding) +
                                ": need kernel >= 1, stride >= 1 and 0 <= padding <= kernel / 2");
}

Shape MaxPool2d::output_shape(const Shape& input) const {
  // Messages are built only on failure: forward allocates nothing once shapes are stable.
  auto what = [&] { return maxpool_name(kernel_, stride_, padding_) + " input"; };
  if (input.rank() != 4)
    throw ShapeError(what() + ": expected rank 4 (N, C, H, W), got " + input.str());
  if (input[2] + 2 * padding_ < kernel_ || input[3] + 2 * padding_ < kernel_)
    throw ShapeError(what() + ": spatial size smaller than the kernel, got " + input.str());
  return {input[0], input[1], (input[2] + 2 * padding_ - kernel_) / stride_ + 1,
          (input[3] + 2 * padding_ - kernel_) / stride_ + 1};
}

const Tensor& MaxPool2d::forward(const Tensor& x) {
  const Shape out = output_shape(x.shape());
  x_shape_ = x.shape();
  y_.resize(out);
  argmax_.resize(static_cast<size_t>(out.numel()));
  if (use_reference_)
    reference::maxpool2d_forward(x.data(), x.n(), x.c(), x.h(), x.w(), kernel_, stride_, padding_,
                                 out[2], out[3], y_.data(), argmax_.data());
  else
    forward_fast(x);
  return y_;
}

// Same scan order and tie rule as the reference; windows are clipped to the input once per
// row / column instead of testing every cell.
void MaxPool2d::forward_fast(const Tensor& x) {
  const int64_t H = x.h(), W = x.w(), Ho = y_.h(), Wo = y_.w();
  const int64_t k = kernel_, s = stride_, p = padding_;
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t nc = 0; nc < x.n() * x.c(); ++nc) {
    const float* xp = x.data() + nc * H * W;
    float* yp = y_.data() + nc * Ho * Wo;
    int64_t* ap = argmax_.data() + nc * Ho * Wo;
    for (int64_t oh = 0; oh < Ho; ++oh) {
      const int64_t h0 = std::max<int64_t>(oh * s - p, 0), h1 = std::min(oh * s - p + k, H);
      for (int64_t ow = 0; ow < Wo; ++ow) {
        const int64_t w0 = std::max<int64_t>(ow * s - p, 0), w1 = std::min(ow * s - p + k, W);
        int64_t best_i = h0 * W + w0;
        float best = xp[best_i];
        for (int64_t ih = h0; ih < h1; ++ih)
          for (int64_t iw = w0; iw < w1; ++iw)
            if (xp[ih * W + iw] > best) {
              best = xp[ih * W + iw];
              best_i = ih * W + iw;
            }
        yp[oh * Wo + ow] = best;
        ap[oh * Wo + ow] = nc * H * W + best_i;
      }
    }
  }
}

const Tensor& MaxPool2d::backward(const Tensor& dy) {
  auto what = [&] { return maxpool_name(kernel_, stride_, padding_) + "::backward dy"; };
  if (x_shape_.rank() == 0) throw std::logic_error(what() + ": called before forward");
  if (dy.shape() != y_.shape()) require_shape(dy, y_.shape(), what());
  dx_.resize(x_shape_);
  if (use_reference_) {
    reference::maxpool2d_backward(dy.data(), argmax_.data(), dx_.numel(), dy.numel(), dx_.data());
    return dx_;
  }
  // Every plane's maxima lie in the same plane of x, so planes scatter independently.
  const int64_t in_plane = x_shape_[2] * x_shape_[3], out_plane = dy.h() * dy.w();
#pragma omp parallel for schedule(static) if (dx_.numel() >= kParallelMinElements)
  for (int64_t nc = 0; nc < x_shape_[0] * x_shape_[1]; ++nc) {
    float* dxp = dx_.data() + nc * in_plane;
    std::fill(dxp, dxp + in_plane, 0.f);
    const float* dyp = dy.data() + nc * out_plane;
    const int64_t* ap = argmax_.data() + nc * out_plane;
    for (int64_t o = 0; o < out_plane; ++o) dx_[ap[o]] += dyp[o];
  }
  return dx_;
}

const Tensor& GlobalAvgPool::forward(const Tensor& x) {
  if (x.rank() != 4) require_rank(x, 4, "GlobalAvgPool input");
  x_shape_ = x.shape();
  y_.resize({x.n(), x.c(), 1, 1});
  const int64_t NC = x.n() * x.c(), HW = x.h() * x.w();
  if (HW == 0) throw ShapeError("GlobalAvgPool input: empty spatial size, got " + x.shape().str());
  if (use_reference_) {
    reference::global_avg_pool_forward(x.data(), NC, HW, y_.data());
    return y_;
  }
#pragma omp parallel for schedule(static) if (x.numel() >= kParallelMinElements)
  for (int64_t nc = 0; nc < NC; ++nc)
    y_[nc] =
        Eigen::Map<const Eigen::ArrayXf>(x.data() + nc * HW, HW).sum() / static_cast<float>(HW);
  return y_;
}

const Tensor& GlobalAvgPool::backward(const Tensor& dy) {
  if (x_shape_.rank() == 0)
    throw std::logic_error("GlobalAvgPool::backward: called before forward");
  if (dy.shape() != y_.shape()) require_shape(dy, y_.shape(), "GlobalAvgPool::backward dy");
  dx_.resize(x_shape_);
  const int64_t NC = x_shape_[0] * x_shape_[1], HW = x_shape_[2] * x_shape_[3];
  if (use_reference_) {
    reference::global_avg_pool_backward(dy.data(), NC, HW, dx_.data());
    return dx_;
  }
#pragma omp parallel for schedule(static) if (dx_.numel() >= kParallelMinElements)
  for (int64_t nc = 0; nc < NC; ++nc)
    Eigen::Map<Eigen::ArrayXf>(dx_.data() + nc * HW, HW)
        .setConstant(dy[nc] / static_cast<float>(HW));
  return dx_;
}

}  // namespace cullnet::nn
