// im2col_conv_backward_data (conv_im2col.h): the dispatcher and its four variants.
#include <omp.h>

#include <algorithm>

#include "nn/kernels/conv_im2col.h"
#include "nn/kernels/conv_im2col_parts.h"
#include "nn/kernels/workspace.h"

namespace cullnet::nn {

using namespace im2col_parts;

namespace {

// W^T (K, Cout), packed once per call for all products of a variant.
void prepare_wt(PreparedA& Wt, const ConvGeometry& g, const float* w, int64_t columns,
                int64_t uses) {
  const int64_t K = g.K();
  Wt.prepare(
      default_gemm_kernel(), K, g.Cout, MatrixView::transposed(w, K),
      Workspace::for_this_thread().get(Workspace::kPackedA, PreparedA::packed_floats(K, g.Cout)),
      columns, uses);
}

// Small images: dy of all images side by side (Cout, N P), one GEMM dcol (K, N P) = W^T dy
// split over K rows, then col2im (or, pointwise, a copy) per image. Below
// kTransposedBelowWidth columns the GEMM runs transposed, dcol^T (N P, K) = dy^T W: W is
// then Eigen's 48-wide operand, packed from its rows as they lie (docs/kernels.md, "im2col
// backward-data small images batched").
void backward_data_batched(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W, NP = g.N * P;
  Workspace& ws = Workspace::for_this_thread();
  const bool transposed = NP < kTransposedBelowWidth;
  float* dyc = ws.get(Workspace::kOutput, g.Cout * NP);
  float* dcol = ws.get(Workspace::kColumns, K * NP);  // transposed: dcol^T
  float* packed_dy = nullptr;
  PreparedA Wt;
  if (transposed)
    packed_dy = ws.get(Workspace::kPackedA, PreparedA::packed_floats(NP, g.Cout));
  else
    prepare_wt(Wt, g, w, NP, 1);
  PreparedA dyT;  // transposed: dy^T (N P, Cout), packed once for all threads
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    int64_t a, b;
    split(g.Cout, nt, t, a, b);
    batched_output_gradient(g, dy, a, b, dyc);
#pragma omp barrier
    int64_t r0, r1;
    split_rows(K, nt, t, r0, r1);
    if (transposed) {
#pragma omp single
      dyT.prepare(default_gemm_kernel(), NP, g.Cout, MatrixView::transposed(dyc, NP), packed_dy,
                  (K + nt - 1) / nt, 2);
      if (r1 > r0) gemm(dyT, 0, NP, r1 - r0, rm(w + r0, K), dcol + r0, K, false);
    } else if (r1 > r0) {
      gemm(Wt, r0, r1 - r0, NP, rm(dyc, NP), dcol + r0 * NP, NP, false);
    }
#pragma omp barrier
    int64_t c0, c1;
    split(g.Cin, nt, t, c0, c1);
    for (int64_t n = 0; n < g.N; ++n) {
      if (!g.is_pointwise()) zero_planes(dx + n * g.Cin * HW, c0, c1, HW);
      if (g.is_pointwise() && transposed)
        for (int64_t c = c0; c < c1; ++c)
          for (int64_t p = 0; p < P; ++p) dx[(n * g.Cin + c) * P + p] = dcol[(n * P + p) * K + c];
      else if (g.is_pointwise())
        for (int64_t c = c0; c < c1; ++c)
          std::copy(dcol + c * NP + n * P, dcol + c * NP + (n + 1) * P, dx + (n * g.Cin + c) * P);
      else if (transposed)
        col2im_transposed_rows(g, dcol + n * P * K, K, 0, g.Ho, c0, c1, dx + n * g.Cin * HW);
      else
        col2im_rows(g, dcol + n * P, 0, g.Ho, c0, c1, dx + n * g.Cin * HW, NP);
    }
  }
}

// Pointwise: dx(n) = W^T dy(n), split over input channels when the columns are few, else
// over bands of output rows.
void backward_data_pointwise(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  const int threads = omp_get_max_threads();
  const int64_t P = g.P();
  PreparedA Wt;
  if (split_output_channels(g.N * P, g.Cin)) {
    prepare_wt(Wt, g, w, P, g.N);
#pragma omp parallel
    {
      int64_t c0, c1;
      split_rows(g.Cin, omp_get_num_threads(), omp_get_thread_num(), c0, c1);
      if (c1 > c0)
        for (int64_t n = 0; n < g.N; ++n)
          gemm(Wt, c0, c1 - c0, P, rm(dy + n * g.Cout * P, P), dx + (n * g.Cin + c0) * P, P, false);
    }
    return;
  }
  int64_t rows = band_rows(g, g.Cin + g.Cout, kPrivateBandFloats);
  int64_t bands = (g.Ho + rows - 1) / rows;
  if (g.N * bands < 2 * threads) {
    bands = std::min<int64_t>(g.Ho, (2 * threads + g.N - 1) / g.N);
    rows = (g.Ho + bands - 1) / bands;
    bands = (g.Ho + rows - 1) / rows;
  }
  prepare_wt(Wt, g, w, rows * g.Wo, g.N * bands);
#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t task = 0; task < g.N * bands; ++task) {
    const int64_t n = task / bands, oh0 = (task % bands) * rows;
    const int64_t width = (std::min(g.Ho, oh0 + rows) - oh0) * g.Wo;
    gemm(Wt, 0, g.Cin, width, rm(dy + n * g.Cout * P + oh0 * g.Wo, P),
         dx + n * g.Cin * P + oh0 * g.Wo, P, false);
  }
}

// At least as many images as threads: one image per task, with a private column band; no
// barriers.
void backward_data_per_image(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const int64_t rows = band_rows(g, K, kPrivateBandFloats);
  const int64_t band_floats = K * rows * g.Wo;
  float* cols = ws.reserve_private(Workspace::kColumns, band_floats, threads);
  PreparedA Wt;
  prepare_wt(Wt, g, w, rows * g.Wo, g.N * ((g.Ho + rows - 1) / rows));
#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t n = 0; n < g.N; ++n) {
    float* col = cols + Workspace::slice_stride(band_floats) * omp_get_thread_num();
    zero_planes(dx + n * g.Cin * HW, 0, g.Cin, HW);
    for (int64_t oh0 = 0; oh0 < g.Ho; oh0 += rows) {
      const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
      gemm(Wt, 0, K, width, rm(dy + n * g.Cout * P + oh0 * g.Wo, P), col, width, false);
      col2im_rows(g, col, oh0, oh1, 0, g.Cin, dx + n * g.Cin * HW);
    }
  }
}

// Few images: all threads share one column band; the GEMM splits its K rows, col2im splits
// the input channels (each owns its dx planes). Narrow bands run the GEMM transposed,
// dcol^T (width, K) = dy^T W, so that Eigen's 48-wide micro-kernel runs along K; the
// threads split K, and each adds its own channels' entries of dcol^T into dx
// (col2im_transposed_rows; docs/kernels.md, "im2col backward-data transposed shared band").
void backward_data_shared_band(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const int64_t rows = band_rows(g, K, kSharedBandFloats);
  const bool transposed = rows * g.Wo < kTransposedBelowWidth;
  float* col = nullptr;
  float* packed_dy = nullptr;
  PreparedA Wt;
  if (transposed) {
    col = ws.get(Workspace::kOutput, rows * g.Wo * K);  // dcol^T
    packed_dy = ws.get(Workspace::kPackedA, PreparedA::packed_floats(rows * g.Wo, g.Cout));
  } else {
    col = ws.get(Workspace::kColumns, K * rows * g.Wo);
    prepare_wt(Wt, g, w, rows * g.Wo, g.N * ((g.Ho + rows - 1) / rows));
  }
  PreparedA dyT;  // transposed: dy^T (width, Cout) of the band, packed once for all threads
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    int64_t c0, c1;  // this thread's input channels in col2im
    split(g.Cin, nt, t, c0, c1);
    for (int64_t n = 0; n < g.N; ++n) zero_planes(dx + n * g.Cin * HW, c0, c1, HW);
    for (int64_t n = 0; n < g.N; ++n)
      for (int64_t oh0 = 0; oh0 < g.Ho; oh0 += rows) {
        const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
        const float* dy_band = dy + n * g.Cout * P + oh0 * g.Wo;
        int64_t r0, r1;
        split_rows(K, nt, t, r0, r1);
        if (transposed) {
#pragma omp single
          dyT.prepare(default_gemm_kernel(), width, g.Cout, MatrixView::transposed(dy_band, P),
                      packed_dy, K, 2);
          if (r1 > r0) gemm(dyT, 0, width, r1 - r0, rm(w + r0, K), col + r0, K, false);
        } else if (r1 > r0) {
          gemm(Wt, r0, r1 - r0, width, rm(dy_band, P), col + r0 * width, width, false);
        }
#pragma omp barrier
        if (transposed)
          col2im_transposed_rows(g, col, K, oh0, oh1, c0, c1, dx + n * g.Cin * HW);
        else
          col2im_rows(g, col, oh0, oh1, c0, c1, dx + n * g.Cin * HW);
#pragma omp barrier
      }
  }
}

}  // namespace

void im2col_conv_backward_data(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  if (batch_images(g))
    backward_data_batched(g, dy, w, dx);
  else if (g.is_pointwise())
    backward_data_pointwise(g, dy, w, dx);
  else if (g.N >= omp_get_max_threads())
    backward_data_per_image(g, dy, w, dx);
  else
    backward_data_shared_band(g, dy, w, dx);
}

}  // namespace cullnet::nn
