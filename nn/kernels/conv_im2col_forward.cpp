// im2col_conv_forward (conv_im2col.h): the dispatcher and its three variants.
#include <omp.h>

#include <algorithm>
#include <stdexcept>

#include "nn/kernels/conv_im2col.h"
#include "nn/kernels/conv_im2col_parts.h"
#include "nn/kernels/workspace.h"

namespace cullnet::nn {

using namespace im2col_parts;

namespace {

// The forward gathers the column matrix straight into the GEMM's packed blocks from this
// output row width on, one full panel of Eigen's kernel with AVX-512 (docs/kernels.md,
// "im2col forward gathered into packed blocks").
constexpr int64_t kFusedMinRowWidth = 48;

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

// Bands of output pixels, private to a thread: enough of them to keep every thread busy,
// as many per thread (docs/kernels.md, "im2col forward bands"), boundaries on multiples of
// 8 (a band need not hold whole rows).
struct PixelBands {
  int64_t P, bands, max_width;

  PixelBands(const ConvGeometry& g, int threads) : P(g.P()) {
    const int64_t target =
        std::max<int64_t>(8, kPrivateBandFloats / (g.is_pointwise() ? g.Cout : g.K()));
    bands = std::max((P + target - 1) / target, (2 * threads + g.N - 1) / g.N);
    bands = std::min(bands, (P + 7) / 8);
    while ((g.N * bands) % threads != 0 && bands < (P + 7) / 8) ++bands;
    max_width = (P + bands - 1) / bands + 8;
  }
  int64_t begin(int64_t b) const { return std::min(P, (P * b / bands + 7) / 8 * 8); }
};

// By output channels as one transposed GEMM, y^T (N P, Cout) = col^T W^T: the column matrix
// (all images side by side) is built by all threads and packed once as the GEMM's left
// operand, then each thread computes its output channels' columns of y^T and transposes
// them into y's rows.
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

// Small images: the columns of all N images side by side in one (K, N P) matrix, one GEMM
// per thread over its output channels [co0, co1) (so W is packed once and the GEMM is N P
// wide), then the (Cout, N P) result scattered into y's images. The column matrix is built
// by all threads, split by input channel. One image: straight into y (and pointwise: x
// itself is the column matrix).
void forward_by_channels(const ConvGeometry& g, const float* x, const PreparedA& W,
                         const ConvEpilogue& epilogue, float* y) {
  const int64_t K = g.K(), P = g.P(), NP = g.N * P;
  Workspace& ws = Workspace::for_this_thread();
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
}

// Each thread takes whole bands of one image's output pixels. With W packed for Eigen and
// output rows of at least one full GEMM panel, each GEMM block of a band's column matrix is
// gathered from the image straight into the kernel's layout (im2col_pack); otherwise the
// band is written out (im2col_columns) and the GEMM packs it.
void forward_bands(const ConvGeometry& g, const float* x, const PreparedA& W,
                   const PixelBands& bands, const ConvEpilogue& epilogue, float* y) {
  const int threads = omp_get_max_threads();
  const int64_t K = g.K(), P = g.P(), HW = g.H * g.W;
  Workspace& ws = Workspace::for_this_thread();
  const bool fused = !g.is_pointwise() && W.self_contained() && g.Wo >= kFusedMinRowWidth;
  const int64_t band_floats = K * bands.max_width;
  float* cols = g.is_pointwise() || fused
                    ? nullptr
                    : ws.reserve_private(Workspace::kColumns, band_floats, threads);

#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t task = 0; task < g.N * bands.bands; ++task) {
    const int64_t n = task / bands.bands, p0 = bands.begin(task % bands.bands),
                  p1 = bands.begin(task % bands.bands + 1);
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

}  // namespace

void im2col_conv_forward(const ConvGeometry& g, const float* x, const float* w,
                         const ConvEpilogue& epilogue, float* y, const PreparedA* prepared) {
  const int64_t K = g.K();
  const bool by_channels = split_output_channels(g.N * g.P(), g.Cout);
  const PixelBands bands(g, omp_get_max_threads());
  // By channels with W packed here (training) and few columns, the GEMM runs transposed;
  // pointwise layers keep the plain GEMM, which reads x as it is (docs/kernels.md, "im2col
  // forward transposed on few columns").
  if (by_channels && !prepared && !g.is_pointwise() && g.N * g.P() < kTransposedBelowWidth) {
    forward_transposed(g, x, w, epilogue, y);
    return;
  }
  PreparedA local;  // packed once per call, read by every band (by channels: once in all)
  if (!prepared) {
    Workspace& ws = Workspace::for_this_thread();
    local.prepare(default_gemm_kernel(), g.Cout, K, rm(w, K),
                  ws.get(Workspace::kPackedA, PreparedA::packed_floats(g.Cout, K)),
                  by_channels ? g.N * g.P() : bands.max_width, by_channels ? 1 : g.N * bands.bands);
    prepared = &local;
  } else if (prepared->rows() != g.Cout || prepared->depth() != K) {
    throw std::invalid_argument("im2col_conv_forward: prepared W does not match the geometry");
  }
  if (by_channels)
    forward_by_channels(g, x, *prepared, epilogue, y);
  else
    forward_bands(g, x, *prepared, bands, epilogue, y);
}

}  // namespace cullnet::nn
