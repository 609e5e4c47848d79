#include "nn/kernels/winograd.h"

#include <omp.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <vector>

#include "nn/kernels/gemm.h"
#include "nn/kernels/workspace.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace cullnet::nn {

namespace {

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

// out_r = sum_p A(r, p) d_p for r = 0..5, element-wise over [0, n): the transpose of
// apply_at, for the output-gradient transform of backward-weights.
//   A = [1 0 0 0;  1 1 1 1;  1 -1 1 -1;  1 2 4 8;  1 -2 4 -8;  0 0 0 1]
void apply_a(const float* const d[4], float* const out[6], int64_t n) {
  const float *d0 = d[0], *d1 = d[1], *d2 = d[2], *d3 = d[3];
  float *o0 = out[0], *o1 = out[1], *o2 = out[2], *o3 = out[3], *o4 = out[4], *o5 = out[5];
#pragma omp simd
  for (int64_t j = 0; j < n; ++j) {
    const float a0 = d0[j], a1 = d1[j], a2 = d2[j], a3 = d3[j];
    const float s02 = a0 + a2, s13 = a1 + a3;
    const float e = a0 + 4 * a2, f = 2 * a1 + 8 * a3;
    o0[j] = a0;
    o1[j] = s02 + s13;
    o2[j] = s02 - s13;
    o3[j] = e + f;
    o4[j] = e - f;
    o5[j] = a3;
  }
}

// A separable tile transform over T lanes, out = P x P^T for the kIn x kIn tiles x of T
// tiles, where apply(in[kIn], out[kOut], T) computes out_r = sum_i P(r, i) in_i element-wise:
// first down each column of the tiles, into mid (kOut x kIn per tile), then along each row.
// x(i, j) is at in + (i kIn + j) in_stride, mid(r, j) at mid + (r kIn + j) T, and
// out(r, c) is written at out + (r kOut + c) out_stride.
template <int kIn, int kOut, class Apply>
void transform_tiles(Apply apply, const float* in, int64_t in_stride, float* mid, float* out,
                     int64_t out_stride, int64_t T) {
  for (int j = 0; j < kIn; ++j) {
    const float* d[kIn];
    float* o[kOut];
    for (int i = 0; i < kIn; ++i) d[i] = in + (i * kIn + j) * in_stride;
    for (int r = 0; r < kOut; ++r) o[r] = mid + (r * kIn + j) * T;
    apply(d, o, T);
  }
  for (int r = 0; r < kOut; ++r) {
    const float* d[kIn];
    float* o[kOut];
    for (int j = 0; j < kIn; ++j) d[j] = mid + (r * kIn + j) * T;
    for (int c = 0; c < kOut; ++c) o[c] = out + (r * kOut + c) * out_stride;
    apply(d, o, T);
  }
}

// The tiles of one forward: th x tw per image, numbered t = (n th + tr) tw + tc over the
// whole batch, so that a block of consecutive tiles may span tile rows and images.
struct Tiling {
  int64_t th, tw, tiles;
};

Tiling make_tiling(const ConvGeometry& g) {
  Tiling t;
  t.th = (g.Ho + kWinogradTile - 1) / kWinogradTile;
  t.tw = (g.Wo + kWinogradTile - 1) / kWinogradTile;
  t.tiles = g.N * t.th * t.tw;
  return t;
}

// A run of tiles inside one tile row: image n, tile row tr, tile columns [tc0, tc0 + count),
// at offset `offset` inside its block.
struct Segment {
  int64_t n, tr, tc0, count, offset;
};

// Calls fn(segment) for the tile-row pieces of block [b0, b1), in tile order.
template <class Fn>
void for_each_segment(const Tiling& t, int64_t b0, int64_t b1, Fn&& fn) {
  for (int64_t s = b0; s < b1;) {
    const int64_t row = s / t.tw, tc0 = s % t.tw;  // row = n th + tr
    const int64_t count = std::min(t.tw - tc0, b1 - s);
    fn(Segment{row / t.th, row % t.th, tc0, count, s - b0});
    s += count;
  }
}

// A block of T consecutive tiles: its tile-row segments. The transforms below work on a
// whole block of one channel at a time, so that their arithmetic runs over vectors of T
// lanes (T >= 64 with enough tiles) rather than over the few tiles of one tile row.
struct Block {
  const Segment* segments;
  int64_t count;  // segments
  int64_t T;      // tiles
};

// Fills `segments` with the segments of block [b0, b1); storage reused across calls.
Block make_block(const Tiling& t, int64_t b0, int64_t b1, std::vector<Segment>& segments) {
  segments.clear();
  for_each_segment(t, b0, b1, [&](const Segment& s) { segments.push_back(s); });
  return {segments.data(), static_cast<int64_t>(segments.size()), b1 - b0};
}

// Scratch floats one thread needs for any of the block transforms.
int64_t scratch_floats(int64_t T) {
  return 72 * T;
}

// Columns [c0, c0 + n) of input row r of a plane (H rows of W floats), zero outside the
// plane, into out: the rows a segment's tiles read, staged once so that the gathers below
// run without bounds checks instead of each finding its own in-image range (see
// docs/kernels.md, "Winograd row staging").
void stage_row(const float* plane, int64_t H, int64_t W, int64_t r, int64_t c0, int64_t n,
               float* out) {
  if (r < 0 || r >= H) {
    std::fill(out, out + n, 0.f);
    return;
  }
  const float* row = plane + r * W;
  const int64_t lo = std::clamp<int64_t>(-c0, 0, n), hi = std::clamp<int64_t>(W - c0, lo, n);
  std::fill(out, out + lo, 0.f);
  std::copy(row + c0 + lo, row + c0 + hi, out + lo);
  std::fill(out + hi, out + n, 0.f);
}

// V(xi, ., t) = (B^T d B)(xi) for the tiles t of block b of input channel c, with d the
// tile's 6x6 input (zero outside the image), written at v + xi v_stride + t.
// x: (N, Cin, H, W). scratch: scratch_floats(b.T).
void input_transform_block(const ConvGeometry& g, const float* x, int64_t c, const Block& b,
                           float* v, int64_t v_stride, float* scratch) {
  const int64_t T = b.T;
  float* q = scratch;             // q[(k 6 + m) T + t] = d_t(k, m)
  float* mid = scratch + 36 * T;  // (B^T d)(r, m) of each tile; first the staged rows
  for (int64_t i = 0; i < b.count; ++i) {
    const Segment& s = b.segments[i];
    const float* x_c = x + (s.n * g.Cin + c) * g.H * g.W;
    const int64_t width = kWinogradTile * s.count + 2;  // the segment's input columns
    for (int k = 0; k < 6; ++k) {
      float* row = mid + k * width;
      stage_row(x_c, g.H, g.W, kWinogradTile * s.tr - g.pad + k, kWinogradTile * s.tc0 - g.pad,
                width, row);
      for (int m = 0; m < 6; ++m) {
        float* dst = q + (k * 6 + m) * T + s.offset;
        for (int64_t j = 0; j < s.count; ++j) dst[j] = row[m + kWinogradTile * j];
      }
    }
  }
  transform_tiles<6, 6>(apply_bt, q, T, mid, v, v_stride, T);  // B^T d B
}

// The 4x4 output tiles of block b for output channel co, A^T M A from M(xi, co, t) at
// m + xi m_stride + t, plus the epilogue; y: (N, Cout, Ho, Wo), clipped at the image's
// last row and column. scratch: scratch_floats(b.T).
void output_transform_block(const ConvGeometry& g, const float* m, int64_t m_stride, const Block& b,
                            int64_t co, const ConvEpilogue& epilogue, float* y, float* scratch) {
  const int64_t T = b.T;
  float* mid = scratch;         // (A^T M)(p, c) of each tile
  float* o = scratch + 24 * T;  // o[(p 4 + q) T + t] = (A^T M A)_t(p, q)
  transform_tiles<6, 4>(apply_at, m, m_stride, mid, o, T, T);
  for (int64_t i = 0; i < b.count; ++i) {
    const Segment& sg = b.segments[i];
    const int64_t ow0 = kWinogradTile * sg.tc0;
    const int64_t width = std::min(kWinogradTile * sg.count, g.Wo - ow0);
    const int64_t full = width / kWinogradTile;  // tiles that fit whole
    float* y_c = y + (sg.n * g.Cout + co) * g.P();
    for (int p = 0; p < 4; ++p) {
      const int64_t oh = kWinogradTile * sg.tr + p;
      if (oh >= g.Ho) break;
      float* dst = y_c + oh * g.Wo + ow0;
      for (int q = 0; q < 4; ++q) {
        const float* src = o + (p * 4 + q) * T + sg.offset;
        for (int64_t j = 0; j < full; ++j) dst[kWinogradTile * j + q] = src[j];
        if (kWinogradTile * full + q < width) dst[kWinogradTile * full + q] = src[full];
      }
      epilogue.apply(dst, co, co + 1, width, g.Wo);
    }
  }
}

// D(xi, ., t) = (A dY A^T)(xi) for the tiles t of block b of output channel co, with dY
// the tile's 4x4 output gradient (zero past the image's last row and column: those
// outputs do not exist), written at d + xi d_stride + t. dy: (N, Cout, Ho, Wo).
// scratch: scratch_floats(b.T).
void output_gradient_transform_block(const ConvGeometry& g, const float* dy, int64_t co,
                                     const Block& b, float* d, int64_t d_stride, float* scratch) {
  const int64_t T = b.T;
  float* q = scratch;             // q[(p 4 + phase) T + t] = dY_t(p, phase)
  float* mid = scratch + 16 * T;  // (A dY)(r, phase) of each tile; first the staged rows
  for (int64_t i = 0; i < b.count; ++i) {
    const Segment& sg = b.segments[i];
    const float* dy_c = dy + (sg.n * g.Cout + co) * g.P();
    const int64_t width = kWinogradTile * sg.count;
    for (int p = 0; p < 4; ++p) {
      float* row = mid + p * width;
      stage_row(dy_c, g.Ho, g.Wo, kWinogradTile * sg.tr + p, kWinogradTile * sg.tc0, width, row);
      for (int phase = 0; phase < 4; ++phase) {
        float* dst = q + (p * 4 + phase) * T + sg.offset;
        for (int64_t j = 0; j < sg.count; ++j) dst[j] = row[phase + kWinogradTile * j];
      }
    }
  }
  transform_tiles<4, 6>(apply_a, q, T, mid, d, d_stride, T);  // A dY A^T
}

constexpr int kLanes = 16;

// kLanes floats as one value (GCC's and Clang's vector extension: one AVX-512 register, or
// two or four narrower ones; written out, since the compiler's own vectorisation of these
// loops prefers 256-bit vectors on this CPU).
using Lanes = float __attribute__((vector_size(kLanes * sizeof(float))));
// Without AVX-512, GCC warns that passing Lanes by value has another ABI there; these
// functions have internal linkage, so no call crosses an ABI boundary.
#pragma GCC diagnostic ignored "-Wpsabi"

inline Lanes load_lanes(const float* p) {
  Lanes v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store_lanes(float* p, Lanes v) {
  std::memcpy(p, &v, sizeof v);
}

// r_i = sum_k G(i, k) a_k for i = 0..5, lane by lane, with G (6x3) of F(4x4, 3x3) (Lavin &
// Gray, sec. 4.2)
//   G = [1/4 0 0;  -1/6 -1/6 -1/6;  -1/6 1/6 -1/6;  1/24 1/12 1/6;  1/24 -1/12 1/6;  0 0 1]
// and its pattern (rows 1 and 2, 3 and 4 differ in the sign of the a_1 term): 11
// operations where the plain product takes 18.
inline void apply_g(Lanes a0, Lanes a1, Lanes a2, Lanes r[6]) {
  const Lanes e = a0 + a2, f = a0 * (1.f / 24) + a2 * (1.f / 6), h = a1 * (1.f / 12);
  r[0] = a0 * (1.f / 4);
  r[1] = (e + a1) * (-1.f / 6);
  r[2] = (e - a1) * (-1.f / 6);
  r[3] = f + h;
  r[4] = f - h;
  r[5] = a2;
}

// The 36 U(xi) = (G g G^T)(i, j), xi = 6 i + j, of kLanes kernels at once: taps[a 3 + b][l]
// holds tap (a, b) of kernel l; U(xi)'s lanes are written at u + xi stride. Written out in
// lanes because the plain 6 x 3 products compiled to 256-bit vectors were a large share of
// backward-data on small images (docs/kernels.md, "Winograd weight transform in lanes").
void transform_lanes(const float taps[9][kLanes], float* u, int64_t stride) {
  Lanes gg[3][6];  // gg[b][i] = (G g)(i, b)
  for (int b = 0; b < 3; ++b)
    apply_g(load_lanes(taps[b]), load_lanes(taps[3 + b]), load_lanes(taps[6 + b]), gg[b]);
  for (int i = 0; i < 6; ++i) {  // (G g) G^T
    Lanes r[6];
    apply_g(gg[0][i], gg[1][i], gg[2][i], r);
    for (int j = 0; j < 6; ++j) store_lanes(u + (i * 6 + j) * stride, r[j]);
  }
}

// Taps of the kernel that U(xi)(row, col) transforms into lane l of taps (zeros for a lane
// past the matrix): w (Cout, Cin, 3, 3) with (row, col) = (co, ci), or with flip the
// flipped W'(ci, co) at (row, col) = (ci, co); `rows` is U's row count.
inline void gather_taps(const float* w, int64_t rows, int64_t cols, bool flip, int64_t row,
                        int64_t col, int l, float taps[9][kLanes]) {
  if (row >= rows || col >= cols) {
    for (int t = 0; t < 9; ++t) taps[t][l] = 0.f;
    return;
  }
  const float* g = flip ? w + (col * rows + row) * 9 : w + (row * cols + col) * 9;
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) taps[a * 3 + b][l] = flip ? g[(2 - a) * 3 + (2 - b)] : g[a * 3 + b];
}

// All 16 lanes of taps at once, for kernels that all lie inside the matrix: lane l's kernel
// starts at base + offset[l]. With AVX-512, one gather per tap, in place of lane-by-lane
// scalar copies (docs/kernels.md, "Winograd weight transform in lanes").
inline void gather_taps_inside(const float* base, const int32_t offset[kLanes], bool flip,
                               float taps[9][kLanes]) {
#if defined(__AVX512F__)
  const __m512i index = _mm512_loadu_si512(offset);
  for (int t = 0; t < 9; ++t)
    _mm512_storeu_ps(taps[t], _mm512_i32gather_ps(index, base + (flip ? 8 - t : t), 4));
#else
  for (int l = 0; l < kLanes; ++l)
    for (int t = 0; t < 9; ++t) taps[t][l] = base[offset[l] + (flip ? 8 - t : t)];
#endif
}

// Where kernel (row, col) of U's matrix starts in w, as gather_taps reads it.
inline int64_t kernel_offset(int64_t rows, int64_t cols, bool flip, int64_t row, int64_t col) {
  return (flip ? col * rows + row : row * cols + col) * 9;
}

}  // namespace

void winograd_transform_weights(const float* w, int64_t Cout, int64_t Cin, bool flip, float* u) {
  // u(xi, row, col) with (row, col) = (co, ci), or (ci, co) with flip. Each thread owns
  // rows; 16 columns at a time: gather their taps, then U = G g G^T over the 16 lanes
  // (vectorised), written as 36 contiguous runs.
  const int64_t rows = flip ? Cin : Cout, cols = flip ? Cout : Cin;
  int32_t offset[kLanes];  // of the 16 columns' kernels from the first one's
  for (int l = 0; l < kLanes; ++l)
    offset[l] = static_cast<int32_t>(kernel_offset(rows, cols, flip, 0, l));
#pragma omp parallel for schedule(static)
  for (int64_t row = 0; row < rows; ++row) {
    float taps[9][kLanes], out[kWinogradPositions][kLanes];
    for (int64_t col0 = 0; col0 < cols; col0 += kLanes) {
      const int lanes = static_cast<int>(std::min<int64_t>(kLanes, cols - col0));
      if (lanes == kLanes) {  // straight into u
        gather_taps_inside(w + kernel_offset(rows, cols, flip, row, col0), offset, flip, taps);
        transform_lanes(taps, u + row * cols + col0, rows * cols);
        continue;
      }
      for (int l = 0; l < kLanes; ++l) gather_taps(w, rows, cols, flip, row, col0 + l, l, taps);
      transform_lanes(taps, out[0], kLanes);
      for (int xi = 0; xi < kWinogradPositions; ++xi)
        std::copy(out[xi], out[xi] + lanes, u + (xi * rows + row) * cols + col0);
    }
  }
}

namespace {

// Blocks of tiles: a block's V (36, Cin, T) and M (36, Cout, T) take 36 (Cin + Cout) T
// floats. About kBlockFloats of them per block (8 MiB: L3-resident, while one xi's
// U, V and M slices fit L2), but never fewer than kMinBlockTiles tiles, so that each of the
// 36 GEMMs is wide enough to amortise Eigen's packing of U(xi) (docs/kernels.md, "Winograd
// tile blocks").
constexpr int64_t kBlockFloats = int64_t{2} << 20;
constexpr int64_t kMinBlockTiles = 64;
constexpr int64_t kMaxBlockTiles = 512;

struct Blocking {
  int64_t tiles_per_block, blocks;
  bool shared;  // one block at a time, all threads on it (too few tiles for a block each)
};

Blocking make_blocking(const ConvGeometry& g, const Tiling& t, int threads) {
  const int64_t per_tile = kWinogradPositions * (g.Cin + g.Cout);
  const int64_t target =
      std::clamp<int64_t>(kBlockFloats / per_tile, kMinBlockTiles, kMaxBlockTiles);
  Blocking b;
  b.shared = threads > 1 && t.tiles < threads * kMinBlockTiles;
  int64_t blocks = (t.tiles + target - 1) / target;
  if (!b.shared) blocks = (blocks + threads - 1) / threads * threads;  // equal work per thread
  b.tiles_per_block = (t.tiles + blocks - 1) / blocks;
  b.blocks = (t.tiles + b.tiles_per_block - 1) / b.tiles_per_block;
  return b;
}

// M(xi) (Cout, T) = U(xi) (Cout, Cin) V(xi) (Cin, T) for xi in [xi0, xi1).
void tile_gemms(const ConvGeometry& g, const PreparedU& U, const float* V, float* M, int64_t T,
                int64_t xi0, int64_t xi1) {
  for (int64_t xi = xi0; xi < xi1; ++xi)
    gemm(U[xi], 0, g.Cout, T, MatrixView::row_major(V + xi * g.Cin * T, T), M + xi * g.Cout * T, T,
         false);
}

// Block [b0, b1) of tiles, all three stages on this thread.
void forward_block(const ConvGeometry& g, const Tiling& t, const float* x, const PreparedU& U,
                   const ConvEpilogue& epilogue, float* y, int64_t b0, int64_t b1, float* V,
                   float* M, float* scratch, std::vector<Segment>& segments) {
  const Block b = make_block(t, b0, b1, segments);
  for (int64_t c = 0; c < g.Cin; ++c)
    input_transform_block(g, x, c, b, V + c * b.T, g.Cin * b.T, scratch);
  tile_gemms(g, U, V, M, b.T, 0, kWinogradPositions);
  for (int64_t co = 0; co < g.Cout; ++co)
    output_transform_block(g, M + co * b.T, g.Cout * b.T, b, co, epilogue, y, scratch);
}

// Each thread's segment list, kept across calls (no allocation once shapes are stable).
std::vector<Segment>& thread_segments() {
  thread_local std::vector<Segment> segments;
  return segments;
}

}  // namespace

int64_t winograd_prepared_floats(const ConvGeometry& g) {
  return kWinogradPositions * PreparedA::packed_floats(g.Cout, g.Cin);
}

namespace {

// Prepares the 36 U(xi) for products of T columns, each used `uses` times (PreparedA), in
// one parallel region (each packs serially inside it).
void prepare_u(const ConvGeometry& g, GemmKernel kernel, const float* u, float* storage, int64_t T,
               int64_t uses, PreparedU& prepared) {
  const int64_t u_floats = PreparedA::packed_floats(g.Cout, g.Cin);
#pragma omp parallel for schedule(static)
  for (int64_t xi = 0; xi < kWinogradPositions; ++xi)
    prepared[xi].prepare(kernel, g.Cout, g.Cin,
                         MatrixView::row_major(u + xi * g.Cout * g.Cin, g.Cin),
                         storage + xi * u_floats, T, uses);
}

}  // namespace

void winograd_prepare_transforms(const ConvGeometry& g, GemmKernel kernel, const float* u,
                                 float* storage, PreparedU& prepared) {
  const int64_t T = make_blocking(g, make_tiling(g), omp_get_max_threads()).tiles_per_block;
  prepare_u(g, kernel, u, storage, T, 2, prepared);  // kept across calls: always packed
}

void winograd_conv_forward(const ConvGeometry& g, const float* x, const float* u,
                           const ConvEpilogue& epilogue, float* y, const PreparedU* prepared) {
  const int threads = omp_get_max_threads();
  const Tiling t = make_tiling(g);
  const Blocking b = make_blocking(g, t, threads);
  const int64_t T = b.tiles_per_block;
  const int64_t v_floats = kWinogradPositions * g.Cin * T,
                m_floats = kWinogradPositions * g.Cout * T;
  const int64_t s_floats = scratch_floats(T);
  Workspace& ws = Workspace::for_this_thread();
  float* scratch = ws.reserve_private(Workspace::kPartial, s_floats, threads);
  // U(xi) packed once per call for the GEMM kernel, read by every block (one block: each
  // product packs its own, see PreparedA::prepare), unless the caller prepared it.
  PreparedU local;
  if (!prepared) {
    prepare_u(g, default_gemm_kernel(), u, ws.get(Workspace::kPackedA, winograd_prepared_floats(g)),
              T, b.blocks, local);
    prepared = &local;
  } else if ((*prepared)[0].rows() != g.Cout || (*prepared)[0].depth() != g.Cin) {
    throw std::invalid_argument("winograd_conv_forward: prepared U does not match the geometry");
  }
  const PreparedU& U = *prepared;

  if (!b.shared) {
    // Each thread runs whole blocks with private V and M: no barriers.
    float* V = ws.reserve_private(Workspace::kWinogradInput, v_floats, threads);
    float* M = ws.reserve_private(Workspace::kWinogradOutput, m_floats, threads);
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t i = 0; i < b.blocks; ++i) {
      const int me = omp_get_thread_num();
      forward_block(g, t, x, U, epilogue, y, i * T, std::min(t.tiles, (i + 1) * T),
                    V + Workspace::slice_stride(v_floats) * me,
                    M + Workspace::slice_stride(m_floats) * me,
                    scratch + Workspace::slice_stride(s_floats) * me, thread_segments());
    }
    return;
  }

  // Few tiles (small images), large U: all threads share each block so that U is read
  // once per block. The transforms split the channels, the GEMMs split xi.
  float* V = ws.get(Workspace::kWinogradInput, v_floats);
  float* M = ws.get(Workspace::kWinogradOutput, m_floats);
  std::vector<Segment>& segments = thread_segments();
  for (int64_t i = 0; i < b.blocks; ++i) {
    const Block blk = make_block(t, i * T, std::min(t.tiles, (i + 1) * T), segments);
#pragma omp parallel
    {
      float* mine = scratch + Workspace::slice_stride(s_floats) * omp_get_thread_num();
#pragma omp for schedule(static)
      for (int64_t c = 0; c < g.Cin; ++c)
        input_transform_block(g, x, c, blk, V + c * blk.T, g.Cin * blk.T, mine);
#pragma omp for schedule(static)
      for (int64_t xi = 0; xi < kWinogradPositions; ++xi) tile_gemms(g, U, V, M, blk.T, xi, xi + 1);
#pragma omp for schedule(static)
      for (int64_t co = 0; co < g.Cout; ++co)
        output_transform_block(g, M + co * blk.T, g.Cout * blk.T, blk, co, epilogue, y, mine);
    }
  }
}

namespace {

// dx = conv3x3(dy, flipped W^T) with padding 2 - p: an (N, Cout, Ho, Wo) -> (N, Cin, H, W)
// forward.
ConvGeometry backward_data_geometry(const ConvGeometry& g) {
  return ConvGeometry::make(g.N, g.Cout, g.Ho, g.Wo, g.Cin, 3, 1, 2 - g.pad);
}

}  // namespace

bool winograd_transform_packed(const ConvGeometry& g, const float* w, bool flip, float* storage,
                               PreparedU& prepared) {
  if (default_gemm_kernel() != GemmKernel::Eigen) return false;
  const int64_t rows = g.Cout, cols = g.Cin;  // U(xi) (rows, cols)
  const int64_t T = make_blocking(g, make_tiling(g), omp_get_max_threads()).tiles_per_block;
  const int64_t u_floats = PreparedA::packed_floats(rows, cols);
  for (int64_t xi = 0; xi < kWinogradPositions; ++xi)
    prepared[xi].adopt_eigen(rows, cols, storage + xi * u_floats, T);
  const PreparedA& layout = prepared[0];  // all 36 alike
  // 16 lanes = 4 rows x 4 columns of U: lane 4 kk + rr holds (r0 + rr, c0 + kk), which is
  // where Eigen's layout puts them inside one of its 4-row panels and one K block (K blocks
  // are multiples of 8): one 16-float store per xi. At the matrix edges (and for any other
  // panel width, which the offset check catches), element by element.
  int32_t offset[kLanes];  // of the 4 x 4 kernels from that of (r0, c0)
  for (int l = 0; l < kLanes; ++l)
    offset[l] = static_cast<int32_t>(kernel_offset(rows, cols, flip, l % 4, l / 4));
#pragma omp parallel for schedule(static)
  for (int64_t r0 = 0; r0 < rows; r0 += 4) {
    float taps[9][kLanes], out[kWinogradPositions][kLanes];
    for (int64_t c0 = 0; c0 < cols; c0 += 4) {
      if (r0 + 4 <= rows && c0 + 4 <= cols)
        gather_taps_inside(w + kernel_offset(rows, cols, flip, r0, c0), offset, flip, taps);
      else
        for (int l = 0; l < kLanes; ++l)
          gather_taps(w, rows, cols, flip, r0 + l % 4, c0 + l / 4, l, taps);
      const int64_t o = layout.packed_offset(r0, c0);
      const bool contiguous =
          r0 + 4 <= rows && c0 + 4 <= cols && layout.packed_offset(r0 + 3, c0 + 3) == o + 15;
      if (contiguous) {  // straight into the 36 packed matrices
        transform_lanes(taps, storage + o, u_floats);
        continue;
      }
      transform_lanes(taps, out[0], kLanes);
      for (int64_t xi = 0; xi < kWinogradPositions; ++xi) {
        float* u = storage + xi * u_floats;
        for (int l = 0; l < kLanes; ++l) {
          const int64_t r = r0 + l % 4, c = c0 + l / 4;
          if (r < rows && c < cols) u[layout.packed_offset(r, c)] = out[xi][l];
        }
      }
    }
  }
  return true;
}

namespace {

// Runs run(u, prepared) with the transform of w for a forward on fg (flip: the flipped one
// of backward-data) made for this call: packed straight into the Eigen kernel's layout
// (u null), else into a plain u (prepared null) that the forward packs.
template <class Run>
void with_transform(const ConvGeometry& fg, const float* w, bool flip, Run&& run) {
  Workspace& ws = Workspace::for_this_thread();
  PreparedU prepared;
  if (winograd_transform_packed(
          fg, w, flip, ws.get(Workspace::kPackedA, winograd_prepared_floats(fg)), prepared)) {
    run(nullptr, &prepared);
    return;
  }
  float* u = ws.get(Workspace::kWinogradWeights, kWinogradPositions * fg.Cout * fg.Cin);
  winograd_transform_weights(w, flip ? fg.Cin : fg.Cout, flip ? fg.Cout : fg.Cin, flip, u);
  run(u, nullptr);
}

}  // namespace

void winograd_conv_forward_per_call(const ConvGeometry& g, const float* x, const float* w,
                                    const ConvEpilogue& epilogue, float* y) {
  with_transform(g, w, false, [&](const float* u, const PreparedU* prepared) {
    winograd_conv_forward(g, x, u, epilogue, y, prepared);
  });
}

void winograd_conv_backward_data_per_call(const ConvGeometry& g, const float* dy, const float* w,
                                          float* dx) {
  const ConvGeometry back = backward_data_geometry(g);
  with_transform(back, w, true, [&](const float* u, const PreparedU* prepared) {
    winograd_conv_forward(back, dy, u, ConvEpilogue{}, dx, prepared);
  });
}

namespace {

// r_a = sum_i G(i, a) z_i for a = 0..2 (G^T z), lane by lane, with G's pattern.
inline void apply_gt(const Lanes z[6], Lanes r[3]) {
  const Lanes s12 = z[1] + z[2], d12 = z[1] - z[2], s34 = z[3] + z[4], d34 = z[3] - z[4];
  r[0] = z[0] * (1.f / 4) + s12 * (-1.f / 6) + s34 * (1.f / 24);
  r[1] = d12 * (-1.f / 6) + d34 * (1.f / 12);
  r[2] = s12 * (-1.f / 6) + s34 * (1.f / 6) + z[5];
}

// dW(co, ci) += G^T Z(., co, ci) G for co in [co0, co1): Z (36, Cout, Cin) -> dw (Cout, Cin,
// 3, 3), 16 input channels at a time (Z's rows are contiguous in ci). Written with the
// plain 6 x 3 products and zero-initialised arrays (memset calls), this and its neighbours
// were a quarter of ResNet's backward-weights at 7 x 7.
void weight_gradient_transform(const float* Z, int64_t Cout, int64_t Cin, int64_t co0, int64_t co1,
                               float* dw) {
  const int64_t plane = Cout * Cin;
  for (int64_t co = co0; co < co1; ++co)
    for (int64_t ci0 = 0; ci0 < Cin; ci0 += kLanes) {
      const int lanes = static_cast<int>(std::min<int64_t>(kLanes, Cin - ci0));
      Lanes zg[3][6];  // zg[b][i] = (Z G)(i, b)
      for (int i = 0; i < 6; ++i) {
        Lanes z[6], r[3];
        for (int j = 0; j < 6; ++j) {
          const float* row = Z + (i * 6 + j) * plane + co * Cin + ci0;
          if (lanes == kLanes) {
            z[j] = load_lanes(row);
          } else {
            float tail[kLanes] = {};
            std::copy(row, row + lanes, tail);
            z[j] = load_lanes(tail);
          }
        }
        apply_gt(z, r);
        for (int b = 0; b < 3; ++b) zg[b][i] = r[b];
      }
      float out[9][kLanes];  // out[a 3 + b] = (G^T Z G)(a, b)
      for (int b = 0; b < 3; ++b) {
        Lanes r[3];
        apply_gt(zg[b], r);
        for (int a = 0; a < 3; ++a) store_lanes(out[a * 3 + b], r[a]);
      }
      float* dst = dw + (co * Cin + ci0) * 9;
      for (int l = 0; l < lanes; ++l)
        for (int t = 0; t < 9; ++t) dst[l * 9 + t] += out[t][l];
    }
}

}  // namespace

void winograd_conv_backward_weights(const ConvGeometry& g, const float* x, const float* dy,
                                    float* dw, float* db, int64_t block_tiles) {
  const int threads = omp_get_max_threads();
  const Tiling t = make_tiling(g);
  // One block at a time, all threads on it (Z has one owner per xi, so no reduction):
  // blocks as large as the forward's, since here T is the GEMMs' inner dimension.
  const int64_t per_tile = kWinogradPositions * (g.Cin + g.Cout);
  const int64_t target = block_tiles > 0 ? block_tiles
                                         : std::clamp<int64_t>(kBlockFloats / per_tile,
                                                               kMinBlockTiles, kMaxBlockTiles);
  const int64_t blocks = (t.tiles + target - 1) / target;
  const int64_t T = (t.tiles + blocks - 1) / blocks;
  const int64_t s_floats = scratch_floats(T);
  Workspace& ws = Workspace::for_this_thread();
  float* scratch = ws.reserve_private(Workspace::kPartial, s_floats, threads);
  float* V = ws.get(Workspace::kWinogradInput, kWinogradPositions * g.Cin * T);
  float* D = ws.get(Workspace::kWinogradOutput, kWinogradPositions * g.Cout * T);
  float* Z = ws.get(Workspace::kWinogradWeights, kWinogradPositions * g.Cout * g.Cin);
  std::vector<Segment>& segments = thread_segments();
  for (int64_t i = 0; i < blocks; ++i) {
    const Block blk = make_block(t, i * T, std::min(t.tiles, (i + 1) * T), segments);
    const int64_t Tb = blk.T;
#pragma omp parallel
    {
      float* mine = scratch + Workspace::slice_stride(s_floats) * omp_get_thread_num();
      // V = B^T d B of the input tiles, D = A dY A^T of the output-gradient tiles: each
      // thread a share of both (an input channel costs more than an output channel; split
      // as one range, one thread got all the inputs and the other waited for it).
#pragma omp for schedule(static) nowait
      for (int64_t c = 0; c < g.Cin; ++c)
        input_transform_block(g, x, c, blk, V + c * Tb, g.Cin * Tb, mine);
#pragma omp for schedule(static)
      for (int64_t co = 0; co < g.Cout; ++co)
        output_gradient_transform_block(g, dy, co, blk, D + co * Tb, g.Cout * Tb, mine);
        // Z(xi) (Cout, Cin) += D(xi) (Cout, Tb) V(xi)^T (Tb, Cin); static: each thread keeps
        // its xi (and their Z) across blocks.
#pragma omp for schedule(static)
      for (int64_t xi = 0; xi < kWinogradPositions; ++xi)
        gemm(g.Cout, g.Cin, Tb, MatrixView::row_major(D + xi * g.Cout * Tb, Tb),
             MatrixView::transposed(V + xi * g.Cin * Tb, Tb), Z + xi * g.Cout * g.Cin, g.Cin,
             i > 0);
    }
  }
#pragma omp parallel for schedule(static)
  for (int64_t co = 0; co < g.Cout; ++co) {
    weight_gradient_transform(Z, g.Cout, g.Cin, co, co + 1, dw);
    if (db) {
      double sum = 0;
      for (int64_t n = 0; n < g.N; ++n) {
        const float* row = dy + (n * g.Cout + co) * g.P();
        float s = 0;
#pragma omp simd reduction(+ : s)
        for (int64_t p = 0; p < g.P(); ++p) s += row[p];
        sum += s;
      }
      db[co] += static_cast<float>(sum);
    }
  }
}

}  // namespace cullnet::nn
