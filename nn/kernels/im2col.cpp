#include "nn/kernels/im2col.h"

#include <algorithm>
#include <cstring>

namespace cullnet::nn {

namespace {

// Output columns ow whose input column ow s - p + kw lies inside [0, W): [lo, hi).
void valid_columns(const ConvGeometry& g, int64_t kw, int64_t& lo, int64_t& hi) {
  const int64_t off = kw - g.pad;  // iw = ow s + off
  lo = off >= 0 ? 0 : (-off + g.stride - 1) / g.stride;
  hi = g.W - off <= 0 ? 0 : (g.W - off + g.stride - 1) / g.stride;
  hi = std::min(hi, g.Wo);
  lo = std::min(lo, hi);
}

}  // namespace

void im2col_rows(const ConvGeometry& g, const float* x, int64_t oh0, int64_t oh1, int64_t ci0,
                 int64_t ci1, float* col, int64_t ld) {
  const int64_t band = ld > 0 ? ld : (oh1 - oh0) * g.Wo;
  for (int64_t ci = ci0; ci < ci1; ++ci)
    for (int64_t kh = 0; kh < g.k; ++kh)
      for (int64_t kw = 0; kw < g.k; ++kw) {
        float* row = col + ((ci * g.k + kh) * g.k + kw) * band;
        int64_t lo, hi;
        valid_columns(g, kw, lo, hi);
        const int64_t off = kw - g.pad;
        for (int64_t oh = oh0; oh < oh1; ++oh) {
          float* dst = row + (oh - oh0) * g.Wo;
          const int64_t ih = oh * g.stride - g.pad + kh;
          if (ih < 0 || ih >= g.H) {
            std::memset(dst, 0, g.Wo * sizeof(float));
            continue;
          }
          const float* src = x + (ci * g.H + ih) * g.W;  // iw = ow s + off
          for (int64_t ow = 0; ow < lo; ++ow) dst[ow] = 0.f;
          if (g.stride == 1) {
            if (hi > lo) std::memcpy(dst + lo, src + lo + off, (hi - lo) * sizeof(float));
          } else {
            for (int64_t ow = lo; ow < hi; ++ow) dst[ow] = src[ow * g.stride + off];
          }
          for (int64_t ow = hi; ow < g.Wo; ++ow) dst[ow] = 0.f;
        }
      }
}

void col2im_rows(const ConvGeometry& g, const float* col, int64_t oh0, int64_t oh1, int64_t ci0,
                 int64_t ci1, float* dx, int64_t ld) {
  const int64_t band = ld > 0 ? ld : (oh1 - oh0) * g.Wo;
  for (int64_t ci = ci0; ci < ci1; ++ci)
    for (int64_t kh = 0; kh < g.k; ++kh)
      for (int64_t kw = 0; kw < g.k; ++kw) {
        const float* row = col + ((ci * g.k + kh) * g.k + kw) * band;
        int64_t lo, hi;
        valid_columns(g, kw, lo, hi);
        const int64_t off = kw - g.pad;
        for (int64_t oh = oh0; oh < oh1; ++oh) {
          const int64_t ih = oh * g.stride - g.pad + kh;
          if (ih < 0 || ih >= g.H) continue;
          const float* src = row + (oh - oh0) * g.Wo;
          float* dst = dx + (ci * g.H + ih) * g.W;  // iw = ow s + off
          if (g.stride == 1) {
            for (int64_t ow = lo; ow < hi; ++ow) dst[ow + off] += src[ow];
          } else {
            for (int64_t ow = lo; ow < hi; ++ow) dst[ow * g.stride + off] += src[ow];
          }
        }
      }
}

}  // namespace cullnet::nn
