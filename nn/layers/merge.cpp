#include "nn/layers/merge.h"

// GCC 12 reports false -W(maybe-)uninitialized inside its own AVX-512 intrinsics when
// inlining Eigen's vector code (-O3, and -O1 in the sanitizer build); the warning is about
// the compiler's header, not ours.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <Eigen/Core>
#include <algorithm>
#include <stdexcept>

#include "nn/layers/parallel.h"
#include "nn/reference/merge_ref.h"

namespace cullnet::nn {

const Tensor& Add::forward(const Tensor& a, const Tensor& b) {
  if (a.shape() != b.shape()) require_same_shape(a, b, "Add inputs");
  y_.resize(a.shape());
  if (use_reference_) {
    reference::add_forward(a.data(), b.data(), a.numel(), y_.data());
    return y_;
  }
  detail::parallel_ranges(a.numel(), [&](int64_t begin, int64_t end) {
    using ConstMap = Eigen::Map<const Eigen::ArrayXf>;
    Eigen::Map<Eigen::ArrayXf>(y_.data() + begin, end - begin) =
        ConstMap(a.data() + begin, end - begin) + ConstMap(b.data() + begin, end - begin);
  });
  return y_;
}

const Tensor& Concat::forward(const Tensor& a, const Tensor& b) {
  if (a.rank() != 4) require_rank(a, 4, "Concat input a");
  if (b.rank() != 4) require_rank(b, 4, "Concat input b");
  if (a.n() != b.n() || a.h() != b.h() || a.w() != b.w())
    throw ShapeError("Concat inputs: N, H, W must match, got " + a.shape().str() + " and " +
                     b.shape().str());
  ca_ = a.c();
  cb_ = b.c();
  const int64_t N = a.n(), HW = a.h() * a.w();
  y_.resize({N, ca_ + cb_, a.h(), a.w()});
  if (use_reference_) {
    reference::concat_forward(a.data(), b.data(), N, ca_, cb_, HW, y_.data());
    return y_;
  }
  // Per sample, a's and b's channels are each one contiguous block.
  const int64_t la = ca_ * HW, lb = cb_ * HW;
#pragma omp parallel for schedule(static) if (y_.numel() >= detail::kParallelMinElements)
  for (int64_t n = 0; n < N; ++n) {
    std::copy(a.data() + n * la, a.data() + (n + 1) * la, y_.data() + n * (la + lb));
    std::copy(b.data() + n * lb, b.data() + (n + 1) * lb, y_.data() + n * (la + lb) + la);
  }
  return y_;
}

void Concat::backward(const Tensor& dy, Tensor& da, Tensor& db) const {
  if (y_.rank() == 0) throw std::logic_error("Concat::backward: called before forward");
  if (dy.shape() != y_.shape()) require_shape(dy, y_.shape(), "Concat::backward dy");
  const int64_t N = dy.n(), HW = dy.h() * dy.w();
  da.resize({N, ca_, dy.h(), dy.w()});
  db.resize({N, cb_, dy.h(), dy.w()});
  if (use_reference_) {
    reference::concat_backward(dy.data(), N, ca_, cb_, HW, da.data(), db.data());
    return;
  }
  const int64_t la = ca_ * HW, lb = cb_ * HW;
#pragma omp parallel for schedule(static) if (dy.numel() >= detail::kParallelMinElements)
  for (int64_t n = 0; n < N; ++n) {
    const float* src = dy.data() + n * (la + lb);
    std::copy(src, src + la, da.data() + n * la);
    std::copy(src + la, src + la + lb, db.data() + n * lb);
  }
}

}  // namespace cullnet::nn
