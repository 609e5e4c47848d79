#include "nn/kernels/winograd.h"

// GCC 12 at -O1 (the sanitizer build) reports a false -Wuninitialized inside its own
// avx512fintrin.h (`__m512 __Y = __Y`) when inlining Eigen's GEMM packing.
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <omp.h>

#include <Eigen/Core>
#include <algorithm>

#include "nn/kernels/workspace.h"

namespace cullnet::nn {

namespace {

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatrixMap = Eigen::Map<RowMatrix>;
using ConstMatrixMap = Eigen::Map<const RowMatrix>;

// G (6x3) of F(4x4, 3x3) (Lavin & Gray, sec. 4.2).
constexpr double kG[6][3] = {{1.0 / 4, 0, 0},
                             {-1.0 / 6, -1.0 / 6, -1.0 / 6},
                             {-1.0 / 6, 1.0 / 6, -1.0 / 6},
                             {1.0 / 24, 1.0 / 12, 1.0 / 6},
                             {1.0 / 24, -1.0 / 12, 1.0 / 6},
                             {0, 0, 1}};

// out_r = sum_k B^T(r, k) d_k for r = 0..5, element-wise over [0, n):
//   B^T = [4  0 -5  0  1  0;  0 -4 -4  1  1  0;  0  4 -4 -1  1  0;
//          0 -2 -1  2  1  0;  0  2 -1 -2  1  0;  0  4  0 -5  0  1]
void apply_bt(const float* const d[6], float* const out[6], int64_t n) {
  const float *d0 = d[0], *d1 = d[1], *d2 = d[2], *d3 = d[3], *d4 = d[4], *d5 = d[5];
  float *o0 = out[0], *o1 = out[1], *o2 = out[2], *o3 = out[3], *o4 = out[4], *o5 = out[5];
#pragma omp simd
  for (int64_t j = 0; j < n; ++j) {
    const float a0 = d0[j], a1 = d1[j], a2 = d2[j], a3 = d3[j], a4 = d4[j], a5 = d5[j];
    o0[j] = 4 * a0 - 5 * a2 + a4;
    o1[j] = -4 * (a1 + a2) + a3 + a4;
    o2[j] = 4 * (a1 - a2) - a3 + a4;
    o3[j] = 2 * (a3 - a1) - a2 + a4;
    o4[j] = 2 * (a1 - a3) - a2 + a4;
    o5[j] = 4 * a1 - 5 * a3 + a5;
  }
}

// out_p = sum_r A^T(p, r) m_r for p = 0..3, element-wise over [0, n):
//   A^T = [1 1 1 1 1 0;  0 1 -1 2 -2 0;  0 1 1 4 4 0;  0 1 -1 8 -8 1]
void apply_at(const float* const m[6], float* const out[4], int64_t n) {
  const float *m0 = m[0], *m1 = m[1], *m2 = m[2], *m3 = m[3], *m4 = m[4], *m5 = m[5];
  float *o0 = out[0], *o1 = out[1], *o2 = out[2], *o3 = out[3];
#pragma omp simd
  for (int64_t j = 0; j < n; ++j) {
    const float s12 = m1[j] + m2[j], d12 = m1[j] - m2[j];
    const float s34 = m3[j] + m4[j], d34 = m3[j] - m4[j];
    o0[j] = m0[j] + s12 + s34;
    o1[j] = d12 + 2 * d34;
    o2[j] = s12 + 4 * s34;
    o3[j] = d12 + 8 * d34 + m5[j];
  }
}

struct Tiling {
  int64_t th, tw;      // tile rows and columns of one image
  int64_t chunk_rows;  // tile rows per chunk
  int64_t lane;        // tw + 1: length of the per-phase scratch arrays
};

Tiling make_tiling(const ConvGeometry& g) {
  Tiling t;
  t.th = (g.Ho + kWinogradTile - 1) / kWinogradTile;
  t.tw = (g.Wo + kWinogradTile - 1) / kWinogradTile;
  t.lane = t.tw + 1;
  // V and M of a chunk: 36 (Cin + Cout) floats per tile, about 8 MiB in all.
  const int64_t per_row = kWinogradPositions * (g.Cin + g.Cout) * t.tw;
  t.chunk_rows = std::clamp<int64_t>((int64_t{2} << 20) / per_row, 1, t.th);
  return t;
}

// V(xi, c, (tr - tr0) tw + j) for one channel plane x_c (H, W) and tile row tr.
// scratch: 48 lanes.
void input_transform_row(const ConvGeometry& g, const Tiling& t, const float* x_c, int64_t tr,
                         float* v_row, int64_t v_stride, float* scratch) {
  const int64_t L = t.lane;
  float* q = scratch;            // q[(k 4 + phase) L + j] = x(4 tr - p + k, 4 j + phase - p)
  float* bt = scratch + 24 * L;  // bt[(r 4 + phase) L + j] = sum_k B^T(r, k) q[k, phase, j]
  for (int k = 0; k < 6; ++k) {
    const int64_t ih = kWinogradTile * tr - g.pad + k;
    const bool row_inside = ih >= 0 && ih < g.H;
    const float* src = x_c + (row_inside ? ih : 0) * g.W;
    for (int phase = 0; phase < 4; ++phase) {
      float* dst = q + (k * 4 + phase) * L;
      for (int64_t j = 0; j < L; ++j) {
        const int64_t iw = kWinogradTile * j + phase - g.pad;
        dst[j] = row_inside && iw >= 0 && iw < g.W ? src[iw] : 0.f;
      }
    }
  }
  for (int phase = 0; phase < 4; ++phase) {  // B^T over the tile's rows
    const float* d[6];
    float* o[6];
    for (int k = 0; k < 6; ++k) d[k] = q + (k * 4 + phase) * L;
    for (int r = 0; r < 6; ++r) o[r] = bt + (r * 4 + phase) * L;
    apply_bt(d, o, L);
  }
  for (int r = 0; r < 6; ++r) {  // B over the tile's columns: column m = 4 j + m
    const float* d[6];
    float* o[6];
    for (int m = 0; m < 6; ++m) d[m] = bt + (r * 4 + m % 4) * L + m / 4;
    for (int c = 0; c < 6; ++c) o[c] = v_row + (r * 6 + c) * v_stride;
    apply_bt(d, o, t.tw);
  }
}

// y_k rows of tile row tr from M(xi, k, (tr - tr0) tw + j); scratch: 56 tw floats.
void output_transform_row(const ConvGeometry& g, const Tiling& t, const float* m_row,
                          int64_t m_stride, int64_t tr, int64_t co, const ConvEpilogue& epilogue,
                          float* y_k, float* scratch) {
  const int64_t n = t.tw;
  float* s = scratch;           // s[(r 4 + q) n + j] = sum_c A^T(q, c) M(6 r + c)
  float* o = scratch + 24 * n;  // o[(p 4 + q) n + j] = sum_r A^T(p, r) s[r, q]
  float* row = o + 16 * n;      // one output row, 4 n wide
  for (int r = 0; r < 6; ++r) {
    const float* m[6];
    float* out[4];
    for (int c = 0; c < 6; ++c) m[c] = m_row + (r * 6 + c) * m_stride;
    for (int q = 0; q < 4; ++q) out[q] = s + (r * 4 + q) * n;
    apply_at(m, out, n);
  }
  for (int q = 0; q < 4; ++q) {
    const float* m[6];
    float* out[4];
    for (int r = 0; r < 6; ++r) m[r] = s + (r * 4 + q) * n;
    for (int p = 0; p < 4; ++p) out[p] = o + (p * 4 + q) * n;
    apply_at(m, out, n);
  }
  for (int p = 0; p < 4; ++p) {
    const int64_t oh = kWinogradTile * tr + p;
    if (oh >= g.Ho) break;
    for (int q = 0; q < 4; ++q) {
      const float* src = o + (p * 4 + q) * n;
      for (int64_t j = 0; j < n; ++j) row[4 * j + q] = src[j];
    }
    float* dst = y_k + oh * g.Wo;
    std::copy(row, row + g.Wo, dst);
    epilogue.apply(dst, co, co + 1, g.Wo, g.Wo);
  }
}

}  // namespace

bool winograd_pays_off(const ConvGeometry& g, bool backward_data) {
  const int64_t tiles = ((g.Ho + 3) / 4) * ((g.Wo + 3) / 4);
  return g.Cin >= 16 && g.Cout >= 16 && tiles >= 64;
}

void winograd_transform_weights(const float* w, int64_t Cout, int64_t Cin, bool flip, float* u) {
  const int64_t rows = flip ? Cin : Cout, cols = flip ? Cout : Cin;
  for (int64_t co = 0; co < Cout; ++co)
    for (int64_t ci = 0; ci < Cin; ++ci) {
      const float* g = w + (co * Cin + ci) * 9;
      double kernel[3][3];
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) kernel[a][b] = flip ? g[(2 - a) * 3 + (2 - b)] : g[a * 3 + b];
      double gg[6][3];  // G g
      for (int i = 0; i < 6; ++i)
        for (int b = 0; b < 3; ++b)
          gg[i][b] = kG[i][0] * kernel[0][b] + kG[i][1] * kernel[1][b] + kG[i][2] * kernel[2][b];
      const int64_t row = flip ? ci : co, col = flip ? co : ci;
      for (int i = 0; i < 6; ++i)
        for (int j = 0; j < 6; ++j) {  // (G g) G^T
          const double v = gg[i][0] * kG[j][0] + gg[i][1] * kG[j][1] + gg[i][2] * kG[j][2];
          u[((i * 6 + j) * rows + row) * cols + col] = static_cast<float>(v);
        }
    }
}

namespace {

// One chunk of tile rows [tr0, tr0 + rows) of image n, all three stages on this thread.
void forward_chunk(const ConvGeometry& g, const Tiling& t, const float* x, const float* u,
                   const ConvEpilogue& epilogue, float* y, int64_t n, int64_t tr0, int64_t rows,
                   float* V, float* M, float* scratch) {
  const int64_t T = rows * t.tw;
  for (int64_t c = 0; c < g.Cin; ++c)
    for (int64_t r = 0; r < rows; ++r)
      input_transform_row(g, t, x + (n * g.Cin + c) * g.H * g.W, tr0 + r, V + c * T + r * t.tw,
                          g.Cin * T, scratch);
  for (int64_t xi = 0; xi < kWinogradPositions; ++xi)
    MatrixMap(M + xi * g.Cout * T, g.Cout, T).noalias() =
        ConstMatrixMap(u + xi * g.Cout * g.Cin, g.Cout, g.Cin) *
        ConstMatrixMap(V + xi * g.Cin * T, g.Cin, T);
  for (int64_t co = 0; co < g.Cout; ++co)
    for (int64_t r = 0; r < rows; ++r)
      output_transform_row(g, t, M + co * T + r * t.tw, g.Cout * T, tr0 + r, co, epilogue,
                           y + (n * g.Cout + co) * g.P(), scratch);
}

}  // namespace

void winograd_conv_forward(const ConvGeometry& g, const float* x, const float* u,
                           const ConvEpilogue& epilogue, float* y) {
  const int threads = omp_get_max_threads();
  Tiling t = make_tiling(g);
  Workspace& ws = Workspace::for_this_thread();
  const int64_t scratch_floats = 64 * t.lane;
  float* scratch = ws.reserve_private(Workspace::kPartial, scratch_floats, threads);
  const int64_t per_row = kWinogradPositions * (g.Cin + g.Cout) * t.tw;

  if (t.th >= 4 * threads) {
    // Large images: each thread runs whole chunks with private V and M (no barriers);
    // chunks of about 1 MiB of V + M each, at least two per thread.
    const int64_t rows = std::clamp<int64_t>((int64_t{1} << 18) / per_row, 1,
                                             (t.th + 2 * threads - 1) / (2 * threads));
    const int64_t chunks = (t.th + rows - 1) / rows;
    const int64_t v_floats = kWinogradPositions * g.Cin * rows * t.tw;
    const int64_t m_floats = kWinogradPositions * g.Cout * rows * t.tw;
    float* V = ws.reserve_private(Workspace::kWinogradInput, v_floats, threads);
    float* M = ws.reserve_private(Workspace::kWinogradOutput, m_floats, threads);
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t task = 0; task < g.N * chunks; ++task) {
      const int me = omp_get_thread_num();
      const int64_t n = task / chunks, tr0 = (task % chunks) * rows;
      forward_chunk(g, t, x, u, epilogue, y, n, tr0, std::min(rows, t.th - tr0),
                    V + Workspace::slice_stride(v_floats) * me,
                    M + Workspace::slice_stride(m_floats) * me,
                    scratch + Workspace::slice_stride(scratch_floats) * me);
    }
    return;
  }

  // Small images: few tiles, large U. All threads share each chunk so that U is streamed
  // once per chunk: the transforms split (channel, tile row) pairs, the GEMMs split xi.
  const int64_t T_max = t.chunk_rows * t.tw;
  float* V = ws.get(Workspace::kWinogradInput, kWinogradPositions * g.Cin * T_max);
  float* M = ws.get(Workspace::kWinogradOutput, kWinogradPositions * g.Cout * T_max);
#pragma omp parallel
  {
    float* mine = scratch + Workspace::slice_stride(scratch_floats) * omp_get_thread_num();
    for (int64_t n = 0; n < g.N; ++n)
      for (int64_t tr0 = 0; tr0 < t.th; tr0 += t.chunk_rows) {
        const int64_t rows = std::min(t.chunk_rows, t.th - tr0), T = rows * t.tw;
        // V(xi, c, tile) = B^T d B
#pragma omp for schedule(static)
        for (int64_t task = 0; task < g.Cin * rows; ++task) {
          const int64_t c = task / rows, r = task % rows;
          input_transform_row(g, t, x + (n * g.Cin + c) * g.H * g.W, tr0 + r, V + c * T + r * t.tw,
                              g.Cin * T, mine);
        }
        // M(xi) = U(xi) V(xi)
#pragma omp for schedule(static)
        for (int64_t xi = 0; xi < kWinogradPositions; ++xi)
          MatrixMap(M + xi * g.Cout * T, g.Cout, T).noalias() =
              ConstMatrixMap(u + xi * g.Cout * g.Cin, g.Cout, g.Cin) *
              ConstMatrixMap(V + xi * g.Cin * T, g.Cin, T);
          // y = A^T M A (+ epilogue)
#pragma omp for schedule(static)
        for (int64_t task = 0; task < g.Cout * rows; ++task) {
          const int64_t co = task / rows, r = task % rows;
          output_transform_row(g, t, M + co * T + r * t.tw, g.Cout * T, tr0 + r, co, epilogue,
                               y + (n * g.Cout + co) * g.P(), mine);
        }
      }
  }
}

void winograd_conv_backward_data(const ConvGeometry& g, const float* dy, const float* u,
                                 float* dx) {
  // dx = conv3x3(dy, flipped W^T) with padding 2 - p: an (N, Cout, Ho, Wo) -> (N, Cin, H, W)
  // forward.
  const ConvGeometry back = ConvGeometry::make(g.N, g.Cout, g.Ho, g.Wo, g.Cin, 3, 1, 2 - g.pad);
  winograd_conv_forward(back, dy, u, ConvEpilogue{}, dx);
}

}  // namespace cullnet::nn
