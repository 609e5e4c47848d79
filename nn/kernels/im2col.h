// im2col / col2im over a band of output pixels of ONE image.
//
// The column matrix of output pixels [p0, p1) (p = oh Wo + ow) is (K, Pb) row-major with
// K = Cin k k rows indexed (ci, kh, kw) and Pb = p1 - p0 columns:
//   col((ci k + kh) k + kw, p - p0) = x(ci, oh s - pad + kh, ow s - pad + kw)
// (zero outside the image). With it, y(:, band) = W (Cout, K) * col (K, Pb).
#pragma once

#include <cstdint>

#include "nn/kernels/conv_geometry.h"

namespace cullnet::nn {

// x: (Cin, H, W) of one image; col: the columns [p0, p1) of its column matrix, output
// pixels p = oh Wo + ow (a band need not start or end on an output row), so col is
// (K, p1 - p0) with row stride ld (0: p1 - p0; larger: the columns of several images side
// by side). Writes the rows of input channels [ci0, ci1) (all of col for [0, Cin)), so
// threads may split the channels.
void im2col_columns(const ConvGeometry& g, const float* x, int64_t p0, int64_t p1, int64_t ci0,
                    int64_t ci1, float* col, int64_t ld = 0);
// The same for the whole output rows [oh0, oh1).
inline void im2col_rows(const ConvGeometry& g, const float* x, int64_t oh0, int64_t oh1,
                        int64_t ci0, int64_t ci1, float* col, int64_t ld = 0) {
  im2col_columns(g, x, oh0 * g.Wo, oh1 * g.Wo, ci0, ci1, col, ld);
}

// Rows [k0, k0 + kc) and columns [p0, p0 + n) of the same column matrix into out in the
// GEMM's packed layout of a B block (gemm.h, BlockSource): what im2col_columns and the
// GEMM's packing of its result would write, in one pass.
void im2col_pack(const ConvGeometry& g, const float* x, int64_t k0, int64_t kc, int64_t p0,
                 int64_t n, float* out);

// The adjoint of im2col_rows for input channels [ci0, ci1): ADDS col's entries into
// dx: (Cin, H, W) of one image. col holds all K rows of the band; only the rows of
// channels [ci0, ci1) are read, so threads may split the channels without races.
// ld as in im2col_rows.
void col2im_rows(const ConvGeometry& g, const float* col, int64_t oh0, int64_t oh1, int64_t ci0,
                 int64_t ci1, float* dx, int64_t ld = 0);
// The same from the band's transpose: colT (Pb, K) row-major with row stride ldT, so
// colT(p - oh0 Wo, k) = col(k, p - oh0 Wo). Reads each output pixel's row once, for the
// rows' channels [ci0, ci1), and adds its k k entries of each channel into dx's plane.
void col2im_transposed_rows(const ConvGeometry& g, const float* colT, int64_t ldT, int64_t oh0,
                            int64_t oh1, int64_t ci0, int64_t ci1, float* dx);

}  // namespace cullnet::nn
