// im2col / col2im over a band of output rows of ONE image.
//
// The column matrix of output rows [oh0, oh1) is (K, Pb) row-major with K = Cin k k rows
// indexed (ci, kh, kw) and Pb = (oh1 - oh0) Wo columns indexed (oh, ow):
//   col((ci k + kh) k + kw, (oh - oh0) Wo + ow) = x(ci, oh s - p + kh, ow s - p + kw)
// (zero outside the image). With it, y(:, band) = W (Cout, K) * col (K, Pb).
#pragma once

#include <cstdint>

#include "nn/kernels/conv_geometry.h"

namespace cullnet::nn {

// x: (Cin, H, W) of one image; col: (K, (oh1 - oh0) Wo) with row stride ld (0: the band
// width; larger: the columns of several images side by side). Writes the rows of input
// channels [ci0, ci1) (all of col for [0, Cin)), so threads may split the channels.
void im2col_rows(const ConvGeometry& g, const float* x, int64_t oh0, int64_t oh1, int64_t ci0,
                 int64_t ci1, float* col, int64_t ld = 0);

// The adjoint of im2col_rows for input channels [ci0, ci1): ADDS col's entries into
// dx: (Cin, H, W) of one image. col holds all K rows of the band; only the rows of
// channels [ci0, ci1) are read, so threads may split the channels without races.
// ld as in im2col_rows.
void col2im_rows(const ConvGeometry& g, const float* col, int64_t oh0, int64_t oh1, int64_t ci0,
                 int64_t ci1, float* dx, int64_t ld = 0);

}  // namespace cullnet::nn
