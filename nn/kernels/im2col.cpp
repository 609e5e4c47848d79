#include "nn/kernels/im2col.h"

#include <algorithm>
#include <cstring>
#include <vector>

#include "nn/kernels/gemm.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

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

// dst[i] = src[2 i] for i in [0, n): the stride-2 gather of im2col's rows. Reads src[0,
// 2 n - 1), and src[2 n - 1] too if one_past says it may. With AVX-512, 16 outputs per
// step from two loads and one permute, since the plain loop was a large share of the
// stride-2 layers' forward (docs/kernels.md, "im2col stride-2 gather").
inline void copy_even(const float* src, float* dst, int64_t n, bool one_past) {
#if defined(__AVX512F__)
  const __m512i even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
  int64_t i = 0;
  const int64_t full = one_past ? n : n - 1;  // full steps read src[2 i, 2 i + 32)
  for (; i + 16 <= full; i += 16) {
    const __m512 lo = _mm512_loadu_ps(src + 2 * i), hi = _mm512_loadu_ps(src + 2 * i + 16);
    _mm512_storeu_ps(dst + i, _mm512_permutex2var_ps(lo, even, hi));
  }
  // The last 1..16 outputs: masked loads of the 2 r - 1 floats they need.
  const int64_t r = n - i, reads = 2 * r - 1;
  if (r <= 0) return;
  const __mmask16 lo_mask = static_cast<__mmask16>(reads >= 16 ? 0xFFFF : (1u << reads) - 1);
  const __mmask16 hi_mask = static_cast<__mmask16>(reads <= 16 ? 0 : (1u << (reads - 16)) - 1);
  const __m512 lo = _mm512_maskz_loadu_ps(lo_mask, src + 2 * i);
  const __m512 hi = _mm512_maskz_loadu_ps(hi_mask, src + 2 * i + 16);
  _mm512_mask_storeu_ps(dst + i, static_cast<__mmask16>((1u << r) - 1),
                        _mm512_permutex2var_ps(lo, even, hi));
#else
  for (int64_t i = 0; i < n; ++i) dst[i] = src[2 * i];
#endif
}

// dst[2 i] += src[i] for i in [0, n): the stride-2 scatter of col2im's rows. Touches only
// dst's even floats below 2 n - 1. With AVX-512, 16 inputs per step, spread over the even
// lanes of two vectors by permutes, with masked loads and stores of those lanes.
// Rows this short scatter faster one float at a time (ResNet's 7 -> 4 layer: 0.91x
// vectorised).
constexpr int64_t kMinVectorScatter = 8;
inline void add_even(const float* src, float* dst, int64_t n) {
#if defined(__AVX512F__)
  const __m512i lo_idx = _mm512_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7);
  const __m512i hi_idx =
      _mm512_setr_epi32(8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13, 14, 14, 15, 15);
  constexpr uint32_t kEven = 0x5555u;
  for (int64_t i = 0; i < n; i += 16) {
    const int64_t r = std::min<int64_t>(16, n - i);  // inputs this step
    const __m512 v = _mm512_maskz_loadu_ps(static_cast<__mmask16>((1u << r) - 1), src + i);
    // Lane 2 j of the low vector takes input j < 8, of the high one input 8 + j.
    const auto lanes_below = [](int64_t m) { return m >= 16 ? 0xFFFFu : (1u << m) - 1; };
    const __mmask16 lo = static_cast<__mmask16>(kEven & lanes_below(2 * r));
    const __mmask16 hi = static_cast<__mmask16>(r > 8 ? kEven & lanes_below(2 * (r - 8)) : 0);
    float* d = dst + 2 * i;
    _mm512_mask_storeu_ps(
        d, lo, _mm512_add_ps(_mm512_maskz_loadu_ps(lo, d), _mm512_permutexvar_ps(lo_idx, v)));
    _mm512_mask_storeu_ps(
        d + 16, hi,
        _mm512_add_ps(_mm512_maskz_loadu_ps(hi, d + 16), _mm512_permutexvar_ps(hi_idx, v)));
  }
#else
  for (int64_t i = 0; i < n; ++i) dst[2 * i] += src[i];
#endif
}

// Row k = (ci, kh, kw) of the column matrix at output row oh, columns [a, b), into seg
// (its column a). lo, hi: valid_columns(g, kw).
inline void fill_segment(const ConvGeometry& g, const float* x, int64_t ci, int64_t kh, int64_t kw,
                         int64_t lo, int64_t hi, int64_t oh, int64_t a, int64_t b, float* seg) {
  const int64_t ih = oh * g.stride - g.pad + kh, off = kw - g.pad;  // iw = ow s + off
  if (ih < 0 || ih >= g.H) {
    std::fill(seg, seg + (b - a), 0.f);
    return;
  }
  const float* src = x + (ci * g.H + ih) * g.W;
  const int64_t c0 = std::clamp(lo, a, b), c1 = std::clamp(hi, c0, b);
  for (int64_t ow = a; ow < c0; ++ow) seg[ow - a] = 0.f;
  if (g.stride == 1) {
    if (c1 > c0) std::memcpy(seg + (c0 - a), src + c0 + off, (c1 - c0) * sizeof(float));
  } else if (g.stride == 2) {
    if (c1 > c0) copy_even(src + 2 * c0 + off, seg + (c0 - a), c1 - c0, 2 * c1 + off - 1 < g.W);
  } else {
    for (int64_t ow = c0; ow < c1; ++ow) seg[ow - a] = src[ow * g.stride + off];
  }
  for (int64_t ow = c1; ow < b; ++ow) seg[ow - a] = 0.f;
}

// The parts [a, b) of output rows that columns [p, p + n) span: fn(oh, a, b, j) with j the
// offset of column (oh, a) from p.
template <class Fn>
inline void for_each_row_part(const ConvGeometry& g, int64_t p, int64_t n, Fn&& fn) {
  for (int64_t oh = p / g.Wo, a = p - oh * g.Wo, j = 0; j < n; ++oh, a = 0) {
    const int64_t b = std::min(g.Wo, a + (n - j));
    fn(oh, a, b, j);
    j += b - a;
  }
}

}  // namespace

void im2col_columns(const ConvGeometry& g, const float* x, int64_t p0, int64_t p1, int64_t ci0,
                    int64_t ci1, float* col, int64_t ld) {
  const int64_t band = ld > 0 ? ld : p1 - p0;
  for (int64_t ci = ci0; ci < ci1; ++ci)
    for (int64_t kh = 0; kh < g.k; ++kh)
      for (int64_t kw = 0; kw < g.k; ++kw) {
        float* row = col + ((ci * g.k + kh) * g.k + kw) * band;
        int64_t lo, hi;
        valid_columns(g, kw, lo, hi);
        for_each_row_part(g, p0, p1 - p0, [&](int64_t oh, int64_t a, int64_t b, int64_t j) {
          fill_segment(g, x, ci, kh, kw, lo, hi, oh, a, b, row + j);
        });
      }
}

void im2col_pack(const ConvGeometry& g, const float* x, int64_t k0, int64_t kc, int64_t p0,
                 int64_t n, float* out) {
  // The row parts of every panel, found once: panel (j, w) at out + j kc, row k's w
  // columns at + k w.
  struct Part {
    int64_t oh, a, b;
    float* dst;  // row k0's first column of the part
    int64_t w;   // its panel's width: row k's are at dst + (k - k0) w
  };
  thread_local std::vector<Part> parts;
  parts.clear();
  for (int64_t j = 0; j < n;) {
    const int64_t w = b_panel_width(n - j);
    for_each_row_part(g, p0 + j, w, [&](int64_t oh, int64_t a, int64_t b, int64_t c) {
      parts.push_back({oh, a, b, out + j * kc + c, w});
    });
    j += w;
  }
  const int64_t kk = g.k * g.k;
  for (int64_t k = k0; k < k0 + kc; ++k) {
    const int64_t ci = k / kk, kh = k % kk / g.k, kw = k % g.k;
    int64_t lo, hi;
    valid_columns(g, kw, lo, hi);
    for (const Part& part : parts)
      fill_segment(g, x, ci, kh, kw, lo, hi, part.oh, part.a, part.b, part.dst + (k - k0) * part.w);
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
          } else if (g.stride == 2 && hi - lo >= kMinVectorScatter) {
            add_even(src + lo, dst + 2 * lo + off, hi - lo);
          } else {
            for (int64_t ow = lo; ow < hi; ++ow) dst[ow * g.stride + off] += src[ow];
          }
        }
      }
}

void col2im_transposed_rows(const ConvGeometry& g, const float* colT, int64_t ldT, int64_t oh0,
                            int64_t oh1, int64_t ci0, int64_t ci1, float* dx) {
  const int64_t kk = g.k * g.k, HW = g.H * g.W;
  for (int64_t oh = oh0; oh < oh1; ++oh) {
    const int64_t ih0 = oh * g.stride - g.pad;  // the input row of kh = 0
    const int64_t kh0 = std::max<int64_t>(0, -ih0), kh1 = std::min<int64_t>(g.k, g.H - ih0);
    for (int64_t ow = 0; ow < g.Wo; ++ow) {
      const int64_t iw0 = ow * g.stride - g.pad;
      const int64_t kw0 = std::max<int64_t>(0, -iw0), kw1 = std::min<int64_t>(g.k, g.W - iw0);
      const float* row = colT + ((oh - oh0) * g.Wo + ow) * ldT;
      for (int64_t ci = ci0; ci < ci1; ++ci) {
        const float* src = row + ci * kk;
        const int64_t at = ci * HW + ih0 * g.W + iw0;  // (ih0, iw0) may lie outside the plane
        for (int64_t kh = kh0; kh < kh1; ++kh)
          for (int64_t kw = kw0; kw < kw1; ++kw) dx[at + kh * g.W + kw] += src[kh * g.k + kw];
      }
    }
  }
}

}  // namespace cullnet::nn
