#include "nn/kernels/conv_im2col.h"

#include <omp.h>

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "nn/kernels/gemm.h"
#include "nn/kernels/im2col.h"
#include "nn/kernels/workspace.h"

namespace cullnet::nn {

namespace {

// A column band private to one thread: about this many floats. The GEMM packs its B
// panels from it, so it need not fit L2; wide bands keep the GEMM's N large (K = 4608
// still gets 227 columns).
constexpr int64_t kPrivateBandFloats = int64_t{1} << 18;  // 1 MiB
// Shared column bands (backward passes) are filled and consumed by all threads.
constexpr int64_t kSharedBandFloats = int64_t{1} << 20;  // 4 MiB
// Backward-data and backward-weights gather the images of a batch into one GEMM when
// their outputs have fewer columns than this (ResNet at 7 and 4: 49, 16), up to this many column
// floats (32 MiB).
constexpr int64_t kBatchImagesBelow = 128;
constexpr int64_t kBatchedColumnFloats = int64_t{8} << 20;
// Backward-data's shared-band path runs its GEMM transposed below this band width
// (im2col_conv_backward_data: Darknet's 13x13 layers, 169 columns).
constexpr int64_t kTransposedBelowWidth = 256;
// Backward-weights rewrites its dW block once per band: at least this many columns.
constexpr int64_t kMinWeightBandColumns = 512;
// Backward-weights keeps a private dW per thread up to this size (4 MiB), when there are
// at least this many bands per thread (measured on the 1x1 layers at 13x13, one band:
// the private path ran on one thread, 107 GFLOP/s).
constexpr int64_t kPrivateWeightFloats = int64_t{1} << 20;
constexpr int64_t kMinTasksPerThread = 2;
// Backward-weights' private path runs its GEMMs transposed below this K.
constexpr int64_t kTransposedDwBelowK = 48;
// The forward gathers the column matrix straight into the GEMM's packed blocks from this
// output row width on (one full panel of Eigen's kernel with AVX-512).
constexpr int64_t kFusedMinRowWidth = 48;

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

MatrixView rm(const float* p, int64_t ld) {
  return MatrixView::row_major(p, ld);
}

// Rows [begin, end) of [0, n) for thread i of parts, boundaries on multiples of 8 (the
// GEMM's micro-tile rows) where n allows.
void split_rows(int64_t n, int parts, int i, int64_t& begin, int64_t& end) {
  const int64_t units = (n + 7) / 8;
  begin = std::min(n, units * i / parts * 8);
  end = std::min(n, units * (i + 1) / parts * 8);
}

// Zeroes planes [c0, c1) of HW floats each from p: each thread zeroes the dx planes that
// its col2im then adds into (first touches stay with the thread that uses them; one
// thread zeroing all of dx took 4 % of Darknet's stride-2 backward-data at 104).
void zero_planes(float* p, int64_t c0, int64_t c1, int64_t HW) {
  std::memset(p + c0 * HW, 0, sizeof(float) * (c1 - c0) * HW);
}

// Small images: splitting the output channels over the threads (each GEMM is as wide as
// the batch's columns; the threads share one column matrix) beats bands
// of output rows (narrow GEMMs, N = 16 at 4x4) when the batch's columns are few against
// the output channels.
bool split_output_channels(int64_t columns, int64_t channels) {
  return columns <= 2 * channels;
}

// Input channels [c0, c1) of the column matrix (K, N P) of all N images side by side:
// image n's P columns start at column n P (pointwise: x's channel rows copied).
void batched_columns(const ConvGeometry& g, const float* x, int64_t c0, int64_t c1, float* col) {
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

// Columns [p0, ...) of one image's column matrix as a GEMM operand packed block by block.
class Im2colSource final : public BlockSource {
 public:
  Im2colSource(const ConvGeometry& g, const float* x, int64_t p0) : g_(g), x_(x), p0_(p0) {}
  void pack(int64_t k0, int64_t kc, int64_t j0, int64_t nc, float* out) const override {
    im2col_pack(g_, x_, k0, kc, p0_ + j0, nc, out);
  }

 private:
  const ConvGeometry& g_;
  const float* x_;
  int64_t p0_;
};

// The forward by output channels as one transposed GEMM, y^T (N P, Cout) = col^T W^T: the
// column matrix (all images side by side) is built by all threads and packed once as the
// GEMM's left operand, then each thread computes its output channels' columns of y^T and
// transposes them into y's rows.
void forward_transposed(const ConvGeometry& g, const float* x, const float* w,
                        const ConvEpilogue& epilogue, float* y) {
  const int64_t K = g.K(), P = g.P(), NP = g.N * P;
  Workspace& ws = Workspace::for_this_thread();
  float* col = ws.get(Workspace::kColumns, K * NP);
#pragma omp parallel
  {
    int64_t c0, c1;
    split(g.Cin, omp_get_num_threads(), omp_get_thread_num(), c0, c1);
    batched_columns(g, x, c0, c1, col);
  }
  PreparedA colT;  // col^T (N P, K), packed once for all threads' products
  colT.prepare(default_gemm_kernel(), NP, K, MatrixView::transposed(col, NP),
               ws.get(Workspace::kPackedA, PreparedA::packed_floats(NP, K)),
               (g.Cout + omp_get_max_threads() - 1) / omp_get_max_threads(), 2);
  float* outT = ws.get(Workspace::kOutput, NP * g.Cout);
#pragma omp parallel
  {
    int64_t co0, co1;
    split_rows(g.Cout, omp_get_num_threads(), omp_get_thread_num(), co0, co1);
    if (co1 > co0) {
      gemm(colT, 0, NP, co1 - co0, MatrixView::transposed(w + co0 * K, K), outT + co0, g.Cout,
           false);
      for (int64_t n = 0; n < g.N; ++n)
        for (int64_t co = co0; co < co1; ++co) {
          float* dst = y + (n * g.Cout + co) * P;
          const float* src = outT + n * P * g.Cout + co;
          for (int64_t p = 0; p < P; ++p) dst[p] = src[p * g.Cout];
          epilogue.apply(dst, co, co + 1, P, P);
        }
    }
  }
}

}  // namespace

void im2col_conv_forward(const ConvGeometry& g, const float* x, const float* w,
                         const ConvEpilogue& epilogue, float* y, const PreparedA* prepared) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const bool by_channels = split_output_channels(g.N * P, g.Cout);
  // Bands of output pixels, private to a thread: enough of them to keep every thread busy,
  // as many per thread (dynamic scheduling on 13 bands of 52x52's 4 rows left a thread idle
  // 7 % of the time), boundaries on multiples of 8 (a band need not hold whole rows).
  const int64_t target = std::max<int64_t>(8, kPrivateBandFloats / (g.is_pointwise() ? g.Cout : K));
  int64_t bands = std::max((P + target - 1) / target, (2 * threads + g.N - 1) / g.N);
  bands = std::min(bands, (P + 7) / 8);
  while ((g.N * bands) % threads != 0 && bands < (P + 7) / 8) ++bands;
  const auto band_begin = [&](int64_t b) { return std::min(P, (P * b / bands + 7) / 8 * 8); };
  const int64_t max_width = (P + bands - 1) / bands + 8;
  // By channels with W packed here (training) and few columns (Darknet's 13x13: 169), the
  // GEMM runs transposed, y^T (N P, Cout) = col^T W^T, for the reason backward-data's
  // narrow bands do (below): Eigen's 48-wide micro-kernel then runs along the output
  // channels instead of the 169 columns, of which the last 25 fell to its 16-, 8- and
  // 1-wide kernels. bench_conv fwd_train, 3 runs alternating with the plain GEMM: 13x13
  // 512->1024 6.14-6.56 against 6.65-7.00 ms; ResNet's 3x3 at 4 (8 images, 128 columns)
  // level; pointwise layers at 13x13 lost 10-25 % (x^T must be packed, where the plain
  // GEMM reads x as it is), so they keep the plain GEMM.
  const bool transposed =
      by_channels && !prepared && !g.is_pointwise() && g.N * P < kTransposedBelowWidth;
  if (transposed) {
    forward_transposed(g, x, w, epilogue, y);
    return;
  }
  PreparedA local;  // packed once per call, read by every band (by channels: once in all)
  if (!prepared) {
    local.prepare(default_gemm_kernel(), g.Cout, K, rm(w, K),
                  ws.get(Workspace::kPackedA, PreparedA::packed_floats(g.Cout, K)),
                  by_channels ? g.N * P : max_width, by_channels ? 1 : g.N * bands);
    prepared = &local;
  } else if (prepared->rows() != g.Cout || prepared->depth() != K) {
    throw std::invalid_argument("im2col_conv_forward: prepared W does not match the geometry");
  }
  const PreparedA& W = *prepared;

  if (by_channels) {
    // Small images: the columns of all N images side by side in one (K, N P) matrix, one
    // GEMM per thread over its output channels [co0, co1) (so W is packed once and the
    // GEMM is N P wide), then the (Cout, N P) result scattered into y's images. The
    // column matrix is built by all threads, split by input channel. One image: straight
    // into y (and pointwise: x itself is the column matrix).
    const int64_t NP = g.N * P;
    const bool direct_x = g.is_pointwise() && g.N == 1;
    float* col = direct_x ? nullptr : ws.get(Workspace::kColumns, K * NP);
    float* out = g.N == 1 ? y : ws.get(Workspace::kOutput, g.Cout * NP);
#pragma omp parallel
    {
      const int t = omp_get_thread_num(), nt = omp_get_num_threads();
      int64_t co0, co1, c0, c1;
      split_rows(g.Cout, nt, t, co0, co1);
      split(g.Cin, nt, t, c0, c1);
      if (!direct_x) {
        batched_columns(g, x, c0, c1, col);
#pragma omp barrier
      }
      if (co1 > co0) {
        gemm(W, co0, co1 - co0, NP, rm(direct_x ? x : col, NP), out + co0 * NP, NP, false);
        if (g.N == 1) {
          epilogue.apply(y + co0 * P, co0, co1, P, P);
        } else {
          for (int64_t co = co0; co < co1; ++co)
            for (int64_t n = 0; n < g.N; ++n) {
              float* dst = y + (n * g.Cout + co) * P;
              std::copy(out + co * NP + n * P, out + co * NP + (n + 1) * P, dst);
              epilogue.apply(dst, co, co + 1, P, P);
            }
        }
      }
    }
    return;
  }

  // With W packed for Eigen and output rows of at least one full GEMM panel, each GEMM
  // block of a band's column matrix is gathered from the image straight into the kernel's
  // layout (im2col_pack); otherwise the band is written out (im2col_columns) and the GEMM
  // packs it. Measured fused against not: 416 -> 208 (Darknet's first stride-2 layer)
  // 7.3 against 7.7 ms, ResNet's 7x7 stem 3.06 against 3.21 ms; on rows narrower than a
  // panel, each panel is gathered in several parts and fusing lost 2-4 % (ResNet's
  // stride-2 layers at 28 and 14).
  const bool fused = !g.is_pointwise() && W.self_contained() && g.Wo >= kFusedMinRowWidth;
  const int64_t band_floats = K * max_width;
  float* cols = g.is_pointwise() || fused
                    ? nullptr
                    : ws.reserve_private(Workspace::kColumns, band_floats, threads);

#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t task = 0; task < g.N * bands; ++task) {
    const int64_t n = task / bands, p0 = band_begin(task % bands),
                  p1 = band_begin(task % bands + 1);
    const int64_t width = p1 - p0;
    if (width == 0) continue;
    float* yb = y + n * g.Cout * P + p0;
    if (g.is_pointwise()) {
      gemm(W, 0, g.Cout, width, rm(x + n * g.Cin * P + p0, P), yb, P, false);
    } else if (fused) {
      gemm(W, 0, g.Cout, width, Im2colSource(g, x + n * g.Cin * HW, p0), yb, P, false);
    } else {
      float* col = cols + Workspace::slice_stride(band_floats) * omp_get_thread_num();
      im2col_columns(g, x + n * g.Cin * HW, p0, p1, 0, g.Cin, col);
      gemm(W, 0, g.Cout, width, rm(col, width), yb, P, false);
    }
    epilogue.apply(yb, 0, g.Cout, width, P);
  }
}

void im2col_conv_backward_data(const ConvGeometry& g, const float* dy, const float* w, float* dx) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const int64_t NP = g.N * P;
  const bool batched = g.N > 1 && P < kBatchImagesBelow && K * NP <= kBatchedColumnFloats;
  PreparedA Wt;  // W^T (K, Cout), packed once per call for all products of each path below
  const auto prepare = [&](int64_t columns, int64_t uses) {
    Wt.prepare(default_gemm_kernel(), K, g.Cout, MatrixView::transposed(w, K),
               ws.get(Workspace::kPackedA, PreparedA::packed_floats(K, g.Cout)), columns, uses);
  };

  if (batched) {
    // Small images: dy of all images side by side (Cout, N P), one GEMM dcol (K, N P) =
    // W^T dy split over K rows, then col2im (or, pointwise, a copy) per image. Below 256
    // columns the GEMM runs transposed, dcol^T (N P, K) = dy^T W: W is then Eigen's
    // 48-wide operand, packed from its rows as they lie, where W^T on the 4-wide side was
    // packed 4 floats per row of W (ResNet's 3x3 at 4: 18 % of the layer's time). 3 runs
    // alternating with the plain GEMM, ResNet at 4 (8 images, 128 columns): 3x3 2.66-3.05
    // against 3.03-3.33 ms, 1x1 2048->512 1.19-1.28 against 1.46-1.75, 512->2048 level; at
    // 7 (392 columns) transposed lost 5-40 %.
    const bool transposed = NP < kTransposedBelowWidth;
    float* dyc = ws.get(Workspace::kOutput, g.Cout * NP);
    float* dcol = ws.get(Workspace::kColumns, K * NP);  // transposed: dcol^T
    float* packed_dy = nullptr;
    if (transposed)
      packed_dy = ws.get(Workspace::kPackedA, PreparedA::packed_floats(NP, g.Cout));
    else
      prepare(NP, 1);
    PreparedA dyT;  // transposed: dy^T (N P, Cout), packed once for all threads
#pragma omp parallel
    {
      const int t = omp_get_thread_num(), nt = omp_get_num_threads();
      int64_t a, b;
      split(g.Cout, nt, t, a, b);
      for (int64_t co = a; co < b; ++co)
        for (int64_t n = 0; n < g.N; ++n)
          std::copy(dy + (n * g.Cout + co) * P, dy + (n * g.Cout + co + 1) * P,
                    dyc + co * NP + n * P);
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
    return;
  }

  if (g.is_pointwise()) {  // dx(n) = W^T dy(n)
    if (split_output_channels(g.N * P, g.Cin)) {
      prepare(P, g.N);
#pragma omp parallel
      {
        int64_t c0, c1;
        split_rows(g.Cin, omp_get_num_threads(), omp_get_thread_num(), c0, c1);
        if (c1 > c0)
          for (int64_t n = 0; n < g.N; ++n)
            gemm(Wt, c0, c1 - c0, P, rm(dy + n * g.Cout * P, P), dx + (n * g.Cin + c0) * P, P,
                 false);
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
    prepare(rows * g.Wo, g.N * bands);
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t task = 0; task < g.N * bands; ++task) {
      const int64_t n = task / bands, oh0 = (task % bands) * rows;
      const int64_t width = (std::min(g.Ho, oh0 + rows) - oh0) * g.Wo;
      gemm(Wt, 0, g.Cin, width, rm(dy + n * g.Cout * P + oh0 * g.Wo, P),
           dx + n * g.Cin * P + oh0 * g.Wo, P, false);
    }
    return;
  }

  if (g.N >= threads) {  // one image per task, private column band: no barriers
    const int64_t rows = band_rows(g, K, kPrivateBandFloats);
    const int64_t band_floats = K * rows * g.Wo;
    float* cols = ws.reserve_private(Workspace::kColumns, band_floats, threads);
    prepare(rows * g.Wo, g.N * ((g.Ho + rows - 1) / rows));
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
    return;
  }

  // Few images: all threads share one column band; the GEMM splits its K rows, col2im
  // splits the input channels (each owns its dx planes). Narrow bands (a 13x13 image: 169
  // columns) run the GEMM transposed, dcol^T (width, K) = dy^T W, so that Eigen's 48-wide
  // micro-kernel runs along K and the band's columns are its 4-wide side (as dcol (K,
  // width) the last 25 of 169 columns fell to its 16-, 8- and 1-wide kernels); the threads
  // split K, and each adds its own channels' entries of dcol^T into dx
  // (col2im_transposed_rows; against transposing dcol back for col2im_rows, 5 alternating
  // runs: 13x13 512->1024 median 6.73 against 7.17 ms, the stride-2 layer into 13x13 7.22
  // against 7.34; perf: 4.0 % of the 13x13 layer's time against 7.3 %).
  const int64_t rows = band_rows(g, K, kSharedBandFloats);
  const bool transposed = rows * g.Wo < kTransposedBelowWidth;
  float* col = nullptr;
  float* packed_dy = nullptr;
  if (transposed) {
    col = ws.get(Workspace::kOutput, rows * g.Wo * K);  // dcol^T
    packed_dy = ws.get(Workspace::kPackedA, PreparedA::packed_floats(rows * g.Wo, g.Cout));
  } else {
    col = ws.get(Workspace::kColumns, K * rows * g.Wo);
    prepare(rows * g.Wo, g.N * ((g.Ho + rows - 1) / rows));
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

  const int64_t NP = g.N * P;
  if (g.N > 1 && P < kBatchImagesBelow && K * NP <= kBatchedColumnFloats) {
    // Small images: the columns (K, N P) and dy (Cout, N P) of all images side by side, so
    // that one GEMM per thread (over its rows of dW) sums all images in one pass over dW
    // instead of one pass per image.
    float* col = ws.get(Workspace::kColumns, K * NP);
    float* dyc = ws.get(Workspace::kOutput, g.Cout * NP);
#pragma omp parallel
    {
      const int t = omp_get_thread_num(), nt = omp_get_num_threads();
      int64_t c0, c1, a, b;
      split(g.Cin, nt, t, c0, c1);
      split(g.Cout, nt, t, a, b);
      batched_columns(g, x, c0, c1, col);
      for (int64_t n = 0; n < g.N; ++n) {
        for (int64_t co = a; co < b; ++co)
          std::copy(dy + (n * g.Cout + co) * P, dy + (n * g.Cout + co + 1) * P,
                    dyc + co * NP + n * P);
      }
#pragma omp barrier
      int64_t co0, co1;
      split_rows(g.Cout, nt, t, co0, co1);
      if (co1 > co0)
        gemm(co1 - co0, K, NP, rm(dyc + co0 * NP, NP), MatrixView::transposed(col, NP),
             dw + co0 * K, K, true);
    }
    return;
  }

  const int threads = omp_get_max_threads();
  int64_t private_rows = band_rows(g, K, kPrivateBandFloats);
  if (g.N * ((g.Ho + private_rows - 1) / private_rows) < kMinTasksPerThread * threads) {
    // Too few bands for the private path: narrower ones, if they stay wide enough that
    // rewriting dW once per band is cheap (1x1 256->128 at 52x52: 4 bands of 676 columns,
    // 0.68-0.72 against 0.74-0.83 ms in two sets of alternating runs on the shared path,
    // which packed all of x in each thread; 26x26 in bands of 182 columns lost 15-25 %).
    const int64_t bands = (kMinTasksPerThread * threads + g.N - 1) / g.N;
    const int64_t rows = (g.Ho + bands - 1) / bands;
    if (rows * g.Wo >= kMinWeightBandColumns) private_rows = rows;
  }
  const int64_t private_bands = (g.Ho + private_rows - 1) / private_rows;
  if (g.Cout * K <= kPrivateWeightFloats && g.N * private_bands >= kMinTasksPerThread * threads) {
    // Small dW and enough bands: each thread accumulates whole bands into its own dW copy
    // (no barriers inside the loop), then the copies are summed. With fewer bands than
    // that (a 13x13 or 26x26 image is one or two bands) a thread would idle or the halves
    // would be uneven: the shared path below splits dW's rows instead.
    // With fewer than 48 rows of K (the first layer's 27), each thread's GEMM runs
    // transposed, dW^T (K, Cout) += col dy^T, so that the output channels are Eigen's
    // 48-wide side instead of K's 27, which fell to its 16-, 8- and 1-wide kernels (one
    // thread, (32 x 9984) x (9984 x 27): 43-62 GFLOP/s, transposed 77; bench_conv, 3 runs
    // alternating: Darknet's first layer 2.70-2.71 against 2.94-3.21 ms).
    const bool transposed = K < kTransposedDwBelowK;
    const int64_t dw_floats = g.Cout * K;
    const int64_t rows = private_rows, bands = private_bands, band_floats = K * rows * g.Wo;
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
    return;
  }

  const int64_t rows = g.is_pointwise()
                           ? g.Ho
                           : std::max(band_rows(g, K, kSharedBandFloats),
                                      std::min<int64_t>(g.Ho, kMinWeightBandColumns / g.Wo + 1));
  float* col = g.is_pointwise() ? nullptr : ws.get(Workspace::kColumns, K * rows * g.Wo);

  // All threads share the column band: im2col splits the input channels, the GEMM
  // splits dW's rows, so no thread needs a private dW.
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

}  // namespace cullnet::nn
