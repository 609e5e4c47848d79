// im2col_conv_backward_weights (conv_im2col.h): the dispatcher and its three variants.
#include <omp.h>

#include <algorithm>
#include <cstring>

#include "nn/kernels/conv_im2col.h"
#include "nn/kernels/conv_im2col_parts.h"
#include "nn/kernels/workspace.h"

namespace cullnet::nn {

using namespace im2col_parts;

namespace {

// The private-dW variant: a thread's own dW copy of at most kPrivateWeightFloats (4 MiB),
// used with at least kMinTasksPerThread bands per thread; an image too small for that is
// cut into narrower bands if they keep kMinWeightBandColumns, since each band rewrites the
// thread's dW (docs/kernels.md, "im2col backward-weights private dW").
constexpr int64_t kPrivateWeightFloats = int64_t{1} << 20;
constexpr int64_t kMinTasksPerThread = 2;
constexpr int64_t kMinWeightBandColumns = 512;
// The private variant's GEMMs run transposed below this K, so that the output channels are
// Eigen's 48-wide side (docs/kernels.md, "im2col backward-weights transposed below K = 48").
constexpr int64_t kTransposedDwBelowK = 48;

// db += the row sums of dy, in double.
void bias_gradient(const ConvGeometry& g, const float* dy, float* db) {
  const int64_t P = g.P();
  for (int64_t n = 0; n < g.N; ++n)
    for (int64_t co = 0; co < g.Cout; ++co) {
      const float* row = dy + (n * g.Cout + co) * P;
      double s = 0;
      for (int64_t p = 0; p < P; ++p) s += row[p];
      db[co] += static_cast<float>(s);
    }
}

// Small images: the columns (K, N P) and dy (Cout, N P) of all images side by side, so that
// one GEMM per thread (over its rows of dW) sums all images in one pass over dW instead of
// one pass per image.
void backward_weights_batched(const ConvGeometry& g, const float* x, const float* dy, float* dw) {
  const int64_t K = g.K(), NP = g.N * g.P();
  Workspace& ws = Workspace::for_this_thread();
  float* col = ws.get(Workspace::kColumns, K * NP);
  float* dyc = ws.get(Workspace::kOutput, g.Cout * NP);
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    int64_t c0, c1, a, b;
    split(g.Cin, nt, t, c0, c1);
    split(g.Cout, nt, t, a, b);
    batched_columns(g, x, c0, c1, col);
    batched_output_gradient(g, dy, a, b, dyc);
#pragma omp barrier
    int64_t co0, co1;
    split_rows(g.Cout, nt, t, co0, co1);
    if (co1 > co0)
      gemm(co1 - co0, K, NP, rm(dyc + co0 * NP, NP), MatrixView::transposed(col, NP), dw + co0 * K,
           K, true);
  }
}

// Small dW and enough bands: each thread accumulates whole bands of `rows` output rows into
// its own dW copy (no barriers inside the loop), then the copies are summed. With K below
// kTransposedDwBelowK each GEMM runs transposed, dW^T (K, Cout) += col dy^T.
void backward_weights_private(const ConvGeometry& g, const float* x, const float* dy, float* dw,
                              int64_t rows, int64_t bands) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const bool transposed = K < kTransposedDwBelowK;
  const int64_t dw_floats = g.Cout * K;
  const int64_t band_floats = K * rows * g.Wo;
  float* partial = ws.reserve_private(Workspace::kPartial, dw_floats, threads);
  float* cols =
      g.is_pointwise() ? nullptr : ws.reserve_private(Workspace::kColumns, band_floats, threads);
#pragma omp parallel
  {
    const int me = omp_get_thread_num();
    float* mine = partial + Workspace::slice_stride(dw_floats) * me;
    std::memset(mine, 0, sizeof(float) * dw_floats);
#pragma omp for schedule(static)  // fixed band -> thread map: dW sums in the same order every run
    for (int64_t task = 0; task < g.N * bands; ++task) {
      const int64_t n = task / bands, oh0 = (task % bands) * rows;
      const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
      const float* band = x + n * g.Cin * HW + oh0 * g.Wo;
      int64_t ld = P;
      if (!g.is_pointwise()) {
        float* col = cols + Workspace::slice_stride(band_floats) * me;
        im2col_rows(g, x + n * g.Cin * HW, oh0, oh1, 0, g.Cin, col);
        band = col;
        ld = width;
      }
      const float* dy_band = dy + n * g.Cout * P + oh0 * g.Wo;
      if (transposed)
        gemm(K, g.Cout, width, rm(band, ld), MatrixView::transposed(dy_band, P), mine, g.Cout,
             true);
      else
        gemm(g.Cout, K, width, rm(dy_band, P), MatrixView::transposed(band, ld), mine, K, true);
    }
    const int nt = omp_get_num_threads();
#pragma omp for schedule(static)
    for (int64_t i = 0; i < dw_floats; ++i) {
      const int64_t at = transposed ? i % K * g.Cout + i / K : i;  // dW (co, k) = mine (k, co)
      float sum = 0;
      for (int t = 0; t < nt; ++t) sum += partial[Workspace::slice_stride(dw_floats) * t + at];
      dw[i] += sum;
    }
  }
}

// All threads share the column band: im2col splits the input channels, the GEMM splits
// dW's rows, so no thread needs a private dW.
void backward_weights_shared(const ConvGeometry& g, const float* x, const float* dy, float* dw) {
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const int64_t rows = g.is_pointwise()
                           ? g.Ho
                           : std::max(band_rows(g, K, kSharedBandFloats),
                                      std::min<int64_t>(g.Ho, kMinWeightBandColumns / g.Wo + 1));
  float* col = g.is_pointwise() ? nullptr : ws.get(Workspace::kColumns, K * rows * g.Wo);
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    int64_t co0, co1;
    split_rows(g.Cout, nt, t, co0, co1);
    for (int64_t n = 0; n < g.N; ++n)
      for (int64_t oh0 = 0; oh0 < g.Ho; oh0 += rows) {
        const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
        const float* band = x + n * g.Cin * HW + oh0 * g.Wo;
        int64_t ld = P;
        if (!g.is_pointwise()) {
          int64_t c0, c1;
          split(g.Cin, nt, t, c0, c1);
          im2col_rows(g, x + n * g.Cin * HW, oh0, oh1, c0, c1, col);
#pragma omp barrier
          band = col;
          ld = width;
        }
        if (co1 > co0)
          gemm(co1 - co0, K, width, rm(dy + (n * g.Cout + co0) * P + oh0 * g.Wo, P),
               MatrixView::transposed(band, ld), dw + co0 * K, K, true);
        if (!g.is_pointwise()) {
#pragma omp barrier
        }
      }
  }
}

}  // namespace

void im2col_conv_backward_weights(const ConvGeometry& g, const float* x, const float* dy, float* dw,
                                  float* db) {
  if (db) bias_gradient(g, dy, db);
  if (batch_images(g)) {
    backward_weights_batched(g, x, dy, dw);
    return;
  }
  // The private variant's bands: as wide as the private column band allows, or narrower
  // to give every thread kMinTasksPerThread of them if they stay kMinWeightBandColumns wide.
  const int threads = omp_get_max_threads();
  int64_t rows = band_rows(g, g.K(), kPrivateBandFloats);
  if (g.N * ((g.Ho + rows - 1) / rows) < kMinTasksPerThread * threads) {
    const int64_t bands = (kMinTasksPerThread * threads + g.N - 1) / g.N;
    const int64_t narrower = (g.Ho + bands - 1) / bands;
    if (narrower * g.Wo >= kMinWeightBandColumns) rows = narrower;
  }
  const int64_t bands = (g.Ho + rows - 1) / rows;
  if (g.Cout * g.K() <= kPrivateWeightFloats && g.N * bands >= kMinTasksPerThread * threads)
    backward_weights_private(g, x, dy, dw, rows, bands);
  else
    backward_weights_shared(g, x, dy, dw);
}

}  // namespace cullnet::nn
