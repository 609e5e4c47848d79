// What the three im2col convolution passes (conv_im2col_forward.cpp,
// conv_im2col_backward_data.cpp, conv_im2col_backward_weights.cpp) share: band sizes,
// thread splits and the batched column matrix. Internal to those files.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>

#include "nn/kernels/conv_geometry.h"
#include "nn/kernels/gemm.h"
#include "nn/kernels/im2col.h"

namespace cullnet::nn::im2col_parts {

// A column band private to one thread: about this many floats. The GEMM packs its B
// panels from it, so it need not fit L2; wide bands keep the GEMM's N large (K = 4608
// still gets 227 columns).
constexpr int64_t kPrivateBandFloats = int64_t{1} << 18;  // 1 MiB
// Shared column bands (backward passes) are filled and consumed by all threads.
constexpr int64_t kSharedBandFloats = int64_t{1} << 20;  // 4 MiB
// Backward-data and backward-weights gather the images of a batch into one GEMM when
// their outputs have fewer columns than this (ResNet at 7 and 4: 49, 16), up to this many
// column floats (32 MiB): docs/kernels.md, "im2col backward-data small images batched".
constexpr int64_t kBatchImagesBelow = 128;
constexpr int64_t kBatchedColumnFloats = int64_t{8} << 20;
// Below this many columns a GEMM runs transposed, so that Eigen's 48-wide micro-kernel runs
// along the long side (forward by channels and backward-data; docs/kernels.md, "im2col
// forward transposed on few columns", "im2col backward-data transposed shared band").
constexpr int64_t kTransposedBelowWidth = 256;

// Output rows per band so that a band holds about `max_floats` column-matrix floats.
inline int64_t band_rows(const ConvGeometry& g, int64_t rows_per_column, int64_t max_floats) {
  const int64_t cols = std::max<int64_t>(1, max_floats / std::max<int64_t>(1, rows_per_column));
  return std::clamp<int64_t>(cols / g.Wo, 1, g.Ho);
}

// Splits [0, n) into `parts` nearly equal pieces; piece i is [begin, end).
inline void split(int64_t n, int parts, int i, int64_t& begin, int64_t& end) {
  begin = n * i / parts;
  end = n * (i + 1) / parts;
}

inline MatrixView rm(const float* p, int64_t ld) {
  return MatrixView::row_major(p, ld);
}

// Rows [begin, end) of [0, n) for thread i of parts, boundaries on multiples of 8 (the
// prepared GEMM operand's row alignment) where n allows.
inline void split_rows(int64_t n, int parts, int i, int64_t& begin, int64_t& end) {
  const int64_t units = (n + 7) / 8;
  begin = std::min(n, units * i / parts * 8);
  end = std::min(n, units * (i + 1) / parts * 8);
}

// Zeroes planes [c0, c1) of HW floats each from p: each thread zeroes the dx planes that
// its col2im then adds into, so that first touches stay with the thread that uses them
// (docs/kernels.md, "im2col backward-data zeroing per thread").
inline void zero_planes(float* p, int64_t c0, int64_t c1, int64_t HW) {
  std::memset(p + c0 * HW, 0, sizeof(float) * (c1 - c0) * HW);
}

// Small images: splitting the output channels over the threads (each GEMM is as wide as
// the batch's columns; the threads share one column matrix) beats bands of output rows
// (narrow GEMMs, N = 16 at 4x4) when the batch's columns are few against the output
// channels.
inline bool split_output_channels(int64_t columns, int64_t channels) {
  return columns <= 2 * channels;
}

// Whether the backward passes gather all images into one GEMM (see kBatchImagesBelow).
inline bool batch_images(const ConvGeometry& g) {
  return g.N > 1 && g.P() < kBatchImagesBelow && g.K() * g.N * g.P() <= kBatchedColumnFloats;
}

// Input channels [c0, c1) of the column matrix (K, N P) of all N images side by side:
// image n's P columns start at column n P (pointwise: x's channel rows copied).
inline void batched_columns(const ConvGeometry& g, const float* x, int64_t c0, int64_t c1,
                            float* col) {
  const int64_t P = g.P(), HW = g.H * g.W, NP = g.N * P;
  for (int64_t n = 0; n < g.N; ++n) {
    const float* xn = x + n * g.Cin * HW;
    if (g.is_pointwise())
      for (int64_t c = c0; c < c1; ++c)
        std::copy(xn + c * P, xn + (c + 1) * P, col + c * NP + n * P);
    else
      im2col_rows(g, xn, 0, g.Ho, c0, c1, col + n * P, NP);
  }
}

// dy of all images side by side, (Cout, N P), output channels [co0, co1).
inline void batched_output_gradient(const ConvGeometry& g, const float* dy, int64_t co0,
                                    int64_t co1, float* dyc) {
  const int64_t P = g.P(), NP = g.N * P;
  for (int64_t co = co0; co < co1; ++co)
    for (int64_t n = 0; n < g.N; ++n)
      std::copy(dy + (n * g.Cout + co) * P, dy + (n * g.Cout + co + 1) * P, dyc + co * NP + n * P);
}

}  // namespace cullnet::nn::im2col_parts
