#include "nn/kernels/conv_im2col.h"

// GCC 12 at -O1 (the sanitizer build) reports a false -Wuninitialized inside its own
// avx512fintrin.h (`__m512 __Y = __Y`) when inlining Eigen's GEMM packing.
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <omp.h>

#include <Eigen/Core>
#include <algorithm>
#include <cstring>

#include "nn/kernels/im2col.h"
#include "nn/kernels/workspace.h"

namespace cullnet::nn {

namespace {

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Stride = Eigen::OuterStride<>;
using MatrixMap = Eigen::Map<RowMatrix, Eigen::Unaligned, Stride>;
using ConstMatrixMap = Eigen::Map<const RowMatrix, Eigen::Unaligned, Stride>;

// A column band (private to one thread) of about this many floats stays in L2.
constexpr int64_t kPrivateBandFloats = int64_t{1} << 18;  // 1 MiB
// Shared column bands (backward passes) are filled and consumed by all threads.
constexpr int64_t kSharedBandFloats = int64_t{1} << 20;  // 4 MiB
// Backward-weights rewrites its dW block once per band: at least this many columns.
constexpr int64_t kMinWeightBandColumns = 512;
// Backward-weights keeps a private dW per thread up to this size (4 MiB).
constexpr int64_t kPrivateWeightFloats = int64_t{1} << 20;

// Output rows per band so that a band holds about `max_floats` column-matrix floats.
int64_t band_rows(const ConvGeometry& g, int64_t rows_per_column, int64_t max_floats) {
  const int64_t cols = std::max<int64_t>(1, max_floats / std::max<int64_t>(1, rows_per_column));
  return std::clamp<int64_t>(cols / g.Wo, 1, g.Ho);
}

// Splits [0, n) into `parts` nearly equal pieces; piece i is [begin, end).
void split(int64_t n, int parts, int i, int64_t& begin, int64_t& end) {
  begin = n * i / parts;
  end = n * (i + 1) / parts;
}

ConstMatrixMap cmap(const float* p, int64_t rows, int64_t cols, int64_t ld) {
  return ConstMatrixMap(p, rows, cols, Stride(ld));
}
MatrixMap map(float* p, int64_t rows, int64_t cols, int64_t ld) {
  return MatrixMap(p, rows, cols, Stride(ld));
}

}  // namespace

void im2col_conv_forward(const ConvGeometry& g, const float* x, const float* w,
                         const ConvEpilogue& epilogue, float* y) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P();
  // Bands of output rows, private to a thread; enough of them to keep every thread busy.
  int64_t rows = band_rows(g, g.is_pointwise() ? g.Cout : K, kPrivateBandFloats);
  int64_t bands = (g.Ho + rows - 1) / rows;
  if (g.N * bands < 2 * threads) {
    bands = std::min<int64_t>(g.Ho, (2 * threads + g.N - 1) / g.N);
    rows = (g.Ho + bands - 1) / bands;
    bands = (g.Ho + rows - 1) / rows;
  }
  const int64_t band_floats = K * rows * g.Wo;
  float* cols = g.is_pointwise() ? nullptr
                                 : Workspace::for_this_thread().reserve_private(
                                       Workspace::kColumns, band_floats, threads);
  const ConstMatrixMap W = cmap(w, g.Cout, K, K);

#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t task = 0; task < g.N * bands; ++task) {
    const int64_t n = task / bands, oh0 = (task % bands) * rows;
    const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
    float* yb = y + n * g.Cout * P + oh0 * g.Wo;
    if (g.is_pointwise()) {
      map(yb, g.Cout, width, P).noalias() = W * cmap(x + n * g.Cin * P + oh0 * g.Wo, K, width, P);
    } else {
      float* col = cols + Workspace::slice_stride(band_floats) * omp_get_thread_num();
      im2col_rows(g, x + n * g.Cin * g.H * g.W, oh0, oh1, 0, g.Cin, col);
      map(yb, g.Cout, width, P).noalias() = W * cmap(col, K, width, width);
    }
    epilogue.apply(yb, 0, g.Cout, width, P);
  }
}

void im2col_conv_backward_data(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  const ConstMatrixMap W = cmap(w, g.Cout, K, K);

  if (g.is_pointwise()) {  // dx(n)(:, band) = W^T dy(n)(:, band), bands disjoint
    int64_t rows = band_rows(g, g.Cin + g.Cout, kPrivateBandFloats);
    int64_t bands = (g.Ho + rows - 1) / rows;
    if (g.N * bands < 2 * threads) {
      bands = std::min<int64_t>(g.Ho, (2 * threads + g.N - 1) / g.N);
      rows = (g.Ho + bands - 1) / bands;
      bands = (g.Ho + rows - 1) / rows;
    }
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t task = 0; task < g.N * bands; ++task) {
      const int64_t n = task / bands, oh0 = (task % bands) * rows;
      const int64_t width = (std::min(g.Ho, oh0 + rows) - oh0) * g.Wo;
      map(dx + n * g.Cin * P + oh0 * g.Wo, g.Cin, width, P).noalias() =
          W.transpose() * cmap(dy + n * g.Cout * P + oh0 * g.Wo, g.Cout, width, P);
    }
    return;
  }

  std::memset(dx, 0, sizeof(float) * g.N * g.Cin * HW);
  Workspace& ws = Workspace::for_this_thread();
  if (g.N >= threads) {  // one image per task, private column band: no barriers
    const int64_t rows = band_rows(g, K, kPrivateBandFloats);
    const int64_t band_floats = K * rows * g.Wo;
    float* cols = ws.reserve_private(Workspace::kColumns, band_floats, threads);
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t n = 0; n < g.N; ++n) {
      float* col = cols + Workspace::slice_stride(band_floats) * omp_get_thread_num();
      for (int64_t oh0 = 0; oh0 < g.Ho; oh0 += rows) {
        const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
        map(col, K, width, width).noalias() =
            W.transpose() * cmap(dy + n * g.Cout * P + oh0 * g.Wo, g.Cout, width, P);
        col2im_rows(g, col, oh0, oh1, 0, g.Cin, dx + n * g.Cin * HW);
      }
    }
    return;
  }

  // Few images: all threads share one column band; the GEMM splits its K rows, col2im
  // splits the input channels (each owns its dx planes).
  const int64_t rows = band_rows(g, K, kSharedBandFloats);
  float* col = ws.get(Workspace::kColumns, K * rows * g.Wo);
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    for (int64_t n = 0; n < g.N; ++n)
      for (int64_t oh0 = 0; oh0 < g.Ho; oh0 += rows) {
        const int64_t oh1 = std::min(g.Ho, oh0 + rows), width = (oh1 - oh0) * g.Wo;
        int64_t r0, r1;
        split(K, nt, t, r0, r1);
        if (r1 > r0)
          map(col + r0 * width, r1 - r0, width, width).noalias() =
              W.middleCols(r0, r1 - r0).transpose() *
              cmap(dy + n * g.Cout * P + oh0 * g.Wo, g.Cout, width, P);
#pragma omp barrier
        int64_t c0, c1;
        split(g.Cin, nt, t, c0, c1);
        col2im_rows(g, col, oh0, oh1, c0, c1, dx + n * g.Cin * HW);
#pragma omp barrier
      }
  }
}

void im2col_conv_backward_weights(const ConvGeometry& g, const float* x, const float* dy, float* dw,
                                  float* db) {
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();

  if (db) {
    for (int64_t n = 0; n < g.N; ++n)
      for (int64_t co = 0; co < g.Cout; ++co) {
        const float* row = dy + (n * g.Cout + co) * P;
        double s = 0;
        for (int64_t p = 0; p < P; ++p) s += row[p];
        db[co] += static_cast<float>(s);
      }
  }

  if (g.Cout * K <= kPrivateWeightFloats) {
    // Small dW: each thread accumulates whole bands into its own dW copy (no barriers
    // inside the loop), then the copies are summed.
    const int threads = omp_get_max_threads();
    const int64_t dw_floats = g.Cout * K;
    const int64_t rows = band_rows(g, K, kPrivateBandFloats);
    const int64_t bands = (g.Ho + rows - 1) / rows, band_floats = K * rows * g.Wo;
    float* partial = ws.reserve_private(Workspace::kPartial, dw_floats, threads);
    float* cols =
        g.is_pointwise() ? nullptr : ws.reserve_private(Workspace::kColumns, band_floats, threads);
#pragma omp parallel
    {
      const int me = omp_get_thread_num();
      float* mine = partial + Workspace::slice_stride(dw_floats) * me;
      std::memset(mine, 0, sizeof(float) * dw_floats);
      MatrixMap dW_mine = map(mine, g.Cout, K, K);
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
        dW_mine.noalias() += cmap(dy + n * g.Cout * P + oh0 * g.Wo, g.Cout, width, P) *
                             cmap(band, K, width, ld).transpose();
      }
      const int nt = omp_get_num_threads();
#pragma omp for schedule(static)
      for (int64_t i = 0; i < dw_floats; ++i) {
        float sum = 0;
        for (int t = 0; t < nt; ++t) sum += partial[Workspace::slice_stride(dw_floats) * t + i];
        dw[i] += sum;
      }
    }
    return;
  }

  const int64_t rows = g.is_pointwise()
                           ? g.Ho
                           : std::max(band_rows(g, K, kSharedBandFloats),
                                      std::min<int64_t>(g.Ho, kMinWeightBandColumns / g.Wo + 1));
  float* col = g.is_pointwise() ? nullptr : ws.get(Workspace::kColumns, K * rows * g.Wo);
  MatrixMap dW = map(dw, g.Cout, K, K);

  // All threads share the column band: im2col splits the input channels, the GEMM
  // splits dW's rows, so no thread needs a private dW.
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    int64_t co0, co1;
    split(g.Cout, nt, t, co0, co1);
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
          dW.middleRows(co0, co1 - co0).noalias() +=
              cmap(dy + (n * g.Cout + co0) * P + oh0 * g.Wo, co1 - co0, width, P) *
              cmap(band, K, width, ld).transpose();
        if (!g.is_pointwise()) {
#pragma omp barrier
        }
      }
  }
}

}  // namespace cullnet::nn
