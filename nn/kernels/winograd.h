// Winograd F(4x4, 3x3) convolution (Lavin & Gray, "Fast Algorithms for Convolutional
// Neural Networks", 2016) for 3x3 stride-1 layers with any zero padding.
//
// Each 4x4 output tile Y of one channel pair is, with d the 6x6 input tile at
// (4 i - p, 4 j - p) and g the 3x3 kernel (eq. 8 of the paper, m = 4, r = 3):
//   Y = A^T [ (G g G^T) . (B^T d B) ] A
// Summed over input channels, the element-wise product becomes 36 GEMMs, one per
// transform position xi = 6 a + b:
//   M(xi) (Cout, T) = U(xi) (Cout, Cin) * V(xi) (Cin, T),   T = tiles of the block.
// U = G g G^T is made once per weight update (winograd_transform_weights) and packed for
// the GEMM kernel (gemm.h) once per call; in training, where the weights change every
// step, each call writes it straight into the packed layout (winograd_transform_packed). Tiles are
// numbered over the whole batch, row by row, and cut into blocks of T >= 64 consecutive tiles
// (spanning tile rows and images, about 8 MiB of V and M per block) so that the 36 GEMMs are wide.
// With enough tiles each thread runs whole blocks (V = B^T d B, the GEMMs, the output transform)
// privately; with fewer (small images) all threads share each block: the transforms split (segment,
// channel) pairs and the GEMMs split xi.
//
// Backward-data of a 3x3 stride-1 conv with padding p is the same algorithm: dx is the
// 3x3 convolution of dy with the flipped, transposed kernel W'(ci, co, a, b) =
// W(co, ci, 2 - a, 2 - b) and padding 2 - p (so p <= 2), which is what `flip` builds.
//
// Backward-weights is the dual algorithm F(3x3, 4x4) on the same 6x6 tiles (transposition
// principle): with V = B^T d B the input tile's transform and D = A dY A^T the transform of
// the tile's 4x4 output gradient (zero past the image's edge),
//   dW(co, ci) = G^T [ sum over tiles of D(co) . V(ci) ] G,
// which follows from differentiating Y = A^T [ (G g G^T) . V ] A. The sum over tiles is 36
// GEMMs with the tiles as inner dimension, Z(xi) (Cout, Cin) += D(xi) (Cout, T) V(xi)^T
// (T, Cin), accumulated over blocks of tiles; G^T Z G is applied once at the end. All
// threads share each block: they split the transforms, then the 36 GEMMs by xi, so that
// each Z(xi) has one owner and needs no reduction.
//
// Error: the transforms' constants (1/4, 1/6, 1/24, 8, ...) cost about two decimal digits
// against direct float convolution; the tests bound the error (see winograd_test.cpp):
// 5e-4 of the largest output for forward and backward-data, 1e-4 for backward-weights
// (measured at most 1.1e-5 on full-size Darknet and ResNet layers: its sum over all
// tiles averages the rounding).
#pragma once

#include <array>

#include "nn/kernels/conv_epilogue.h"
#include "nn/kernels/conv_geometry.h"
#include "nn/kernels/gemm.h"

namespace cullnet::nn {

constexpr int kWinogradTile = 4;           // m: output tile side
constexpr int kWinogradInput = 6;          // m + r - 1: input tile side
constexpr int kWinogradPositions = 6 * 6;  // GEMMs per chunk

// Whether the forward pass of g can run as Winograd F(4x4, 3x3).
inline bool winograd_forward_applicable(const ConvGeometry& g) {
  return g.k == 3 && g.stride == 1;
}
// Whether the backward-data pass of g can (padding 2 - p must not be negative).
// Backward-weights can wherever the forward can.
inline bool winograd_backward_data_applicable(const ConvGeometry& g) {
  return winograd_forward_applicable(g) && g.pad <= 2;
}

// Auto's choice: whether Winograd measured faster than im2col on this shape. "Used" is
// the share of the computed 4x4 tile outputs that are outputs of the image (1 at 52x52,
// 0.86 at 26, 0.77 at 14 and 7, 0.69 at 10, 0.66 at 13, 0.39 at 5): below it Winograd's
// 4x fewer multiplications shrink to 4 x used.
//   weights transformed once (inference forward): Winograd on every 3x3 stride-1 layer
//     with Cin, Cout >= 16 whose cached transform (36 Cin Cout floats, 4x the weights)
//     is at most 96 MiB, with used >= 0.6, at least 5 tiles in the batch and Cin Cout
//     tiles >= 2^16 (bench_conv,
//     1 thread, CPU time, effective GFLOP/s Winograd vs im2col; ResNet at batch 8:
//     Darknet 208: 138 vs 112, 104: 200 vs 133, 52: 260 vs 144, 26: 241 vs 125;
//     ResNet 28: 133 vs 112, 14: 121 vs 115, 7: 143 vs 116). The two largest, Darknet's
//     13x13 512 -> 1024 (75 MB of transform each, 7 layers) and ResNet's 4x4 512 -> 512
//     (38 MB, 2 layers), gained little while U was packed for the GEMM in every call
//     (243 vs 215 and 107 vs 105 GFLOP/s) and stayed im2col under a 32 MiB cap; with
//     the packed U kept (conv2d.h) they run in 3.43 vs 5.97 ms and 1.34 vs 2.57 ms
//     (bench_conv fwd, 2 threads, wall), for about 0.4 GB more in the KPN's inference
//     (the packed U replaces the packed W: 75 - 19 MB per 13x13 layer). With few tiles
//     Winograd reads 4x the weights for little work: im2col vs Winograd in ms, 2 threads,
//     packed operands kept: 512 -> 512 at 4x4 (1 tile per image), batch 1: 0.38 vs 0.75,
//     3: 1.17 vs 1.19, 4: 1.61 vs 1.16, 8: 2.57 vs 1.37; 256 -> 256 at 7x7 (4 tiles per
//     image), batch 1: 0.26 vs 0.34, 2: 0.54 vs 0.40; 512 -> 1024 at 13x13 (16 tiles),
//     batch 1: 5.9 vs 4.0. Hence the 5 tiles (cullnet_forward/1: 15 against 18-20 ms
//     without that condition). The stem stays im2col (Cin 3: 29 vs 81). The small
//     networks' layers (2 threads, wall, microseconds per call, im2col vs Winograd):
//     64 -> 128 at 5x5 (used 0.39), batch 8: 223 vs 263, batch 1: 45 vs 90; 32 -> 64 at
//     10x10, batch 1 (9 tiles): 37 vs 53; 16 -> 32 at 20x20, batch 1: 33 vs 44; but
//     64 -> 64 at 7x7, batch 6: 195 vs 167 and 128 -> 256 at 13x13, batch 1: 476 vs 417.
//   transform per call (training forward, backward-data): U must be rebuilt from W each
//     time, which needs enough tiles to amortise: Winograd for Cin, Cout >= 16, at
//     least kMinTilesPerCall tiles in the batch, Cin Cout tiles >= 3 2^16 and used >=
//     0.75 (forward + backward in microseconds, im2col vs Winograd: 16 -> 32 at 20x20,
//     batch 8, 102k: 804 vs 923; 16 -> 16 at 40x40, 205k: 1573 vs 1359; the width-0.125
//     CullNet at batch 32, whose 3x3 layers are all 131k: 73 vs 77 ms per training step;
//     bench_conv, 2 threads,
//     wall, effective GFLOP/s of backward-data Winograd vs im2col, machine under some
//     load, with the block-wide transforms: Darknet 208: 303 vs 182, 104: 454 vs 233,
//     52: 484 vs 247; ResNet at batch 8, 14 (128 tiles): 264 vs 197, 7 (32 tiles): 237
//     vs 195), im2col otherwise (ResNet 4, 8 tiles: 108 vs 193; Darknet 13, used 0.66:
//     about 100 vs 220; the width-0.125 KPN at 160, batch 8, forward + backward in
//     microseconds, im2col vs Winograd: 32 -> 64 at 10x10: 684 vs 847, 64 -> 128 at 5x5:
//     653 vs 1311, which made the whole training step 50 vs 61 ms).
//     Tried for those few-tile layers and not kept: the transform streamed into the 36
//     GEMMs block by block (never written out whole) with the weights on the wide side of
//     Eigen's 48 x 4 kernel and the tiles on the narrow one. It ran backward-data of
//     Darknet 13 (512 -> 1024) in 7.6-12.5 ms against im2col's 7.4-11.8 ms (same runs), and
//     ResNet 4 in 4.2-4.5 against 3.1-3.6 ms: the GEMMs at 16 tiles reached ~170 GFLOP/s
//     and the transform (9 taps gathered per kernel, 36 outputs) cost as much again.
// Backward-weights needs no weight transform per call (only G^T Z G at the end), but its
// GEMMs' inner dimension is the tile count, and Z (36 Cout Cin floats) is read and written
// once per block: it has the same rule, winograd_pays_off(g, true) (Darknet 208: 322 vs
// 221, 104: 472 vs 256, 52: 525 vs 228; ResNet 14: 251 vs 216, 7: 226 vs 209; ResNet 4:
// 148 vs 202, Darknet 13: 158 vs 260).
constexpr int64_t kMinTilesPerCall = 32;
constexpr double kMinUsedPerCall = 0.75;
constexpr double kMinUsedInference = 0.6;
constexpr int64_t kMinInferenceWork = int64_t{1} << 16;  // Cin Cout tiles
constexpr int64_t kMinTilesInference = 5;
constexpr int64_t kMinWorkPerCall = int64_t{3} << 16;             // Cin Cout tiles
constexpr int64_t kMaxCachedTransformFloats = int64_t{24} << 20;  // 96 MiB
bool winograd_pays_off(const ConvGeometry& g, bool transform_per_call);

// w: (Cout, Cin, 3, 3). Writes u: (36, Cout, Cin), or with flip the backward-data
// transform (36, Cin, Cout) of the flipped kernel.
void winograd_transform_weights(const float* w, int64_t Cout, int64_t Cin, bool flip, float* u);

// The 36 U(xi) (Cout, Cin) as GEMM operands.
using PreparedU = std::array<PreparedA, kWinogradPositions>;

// Floats of storage that winograd_prepare_transforms needs for g.
int64_t winograd_prepared_floats(const ConvGeometry& g);
// Packs u (36, g.Cout, g.Cin) for the GEMM kernel `kernel` into storage, for forwards on g
// (any batch; the blocking only tunes it), so that forwards given `prepared` skip packing U
// (inference: conv2d.h). With GemmKernel::Eigen the forwards then read only storage.
void winograd_prepare_transforms(const ConvGeometry& g, GemmKernel kernel, const float* u,
                                 float* storage, PreparedU& prepared);

// y = conv(x) + epilogue for a 3x3 stride-1 geometry g, from u = transform of W
// (36, g.Cout, g.Cin), or from `prepared` (then u is not read and may be null).
// x: (N, Cin, H, W); y: (N, Cout, Ho, Wo) overwritten.
void winograd_conv_forward(const ConvGeometry& g, const float* x, const float* u,
                           const ConvEpilogue& epilogue, float* y,
                           const PreparedU* prepared = nullptr);

// The transform of w (as winograd_transform_weights; flip for backward-data) written
// straight into the Eigen kernel's packed operands (PreparedA::adopt_eigen) for forwards on
// g, the forward that reads U (36, g.Cout, g.Cin): for backward-data, the flipped
// geometry. No plain U is written and nothing is packed afterwards. storage:
// winograd_prepared_floats(g) floats. Returns false, writing nothing, unless the
// process-wide GEMM kernel is Eigen.
bool winograd_transform_packed(const ConvGeometry& g, const float* w, bool flip, float* storage,
                               PreparedU& prepared);

// Forward and backward-data of g with w (Cout, Cin, 3, 3) transformed in the call (training,
// where the weights change every step; y, dx overwritten), into this thread's Workspace:
// winograd_transform_packed, or with another GEMM kernel a plain U that the call packs.
// Against a plain U packed afterwards (bench_conv backward-data, 2 threads, medians of 3
// alternating runs): Darknet's Winograd layers 1.00-1.05x as fast, ResNet's 0.97-1.01x;
// and the layers keep no transform between calls: peak RSS of kpn_train_step 1.91 instead
// of 2.43 GiB (cullnet_train_step 777 instead of 899 MiB).
void winograd_conv_forward_per_call(const ConvGeometry& g, const float* x, const float* w,
                                    const ConvEpilogue& epilogue, float* y);
void winograd_conv_backward_data_per_call(const ConvGeometry& g, const float* dy, const float* w,
                                          float* dx);

// dW (g.Cout, g.Cin, 3, 3) and db (g.Cout; may be null) of a 3x3 stride-1 geometry g,
// accumulated into, from x (N, Cin, H, W) and dy (N, Cout, Ho, Wo). block_tiles > 0 sets
// the tiles per block (tests: many blocks on small shapes); 0 sizes blocks by the cache.
void winograd_conv_backward_weights(const ConvGeometry& g, const float* x, const float* dy,
                                    float* dw, float* db, int64_t block_tiles = 0);

}  // namespace cullnet::nn
