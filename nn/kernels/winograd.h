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
// the GEMM kernel (gemm.h) once per call. Tiles are numbered over the whole batch, row by
// row, and cut into blocks of T >= 64 consecutive tiles (spanning tile rows and images,
// about 8 MiB of V and M per block) so that the 36 GEMMs are wide. With enough tiles each
// thread runs whole blocks (V = B^T d B, the GEMMs, the output transform) privately; with
// fewer (small images) all threads share each block: the transforms split (segment,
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

#include "nn/kernels/conv_epilogue.h"
#include "nn/kernels/conv_geometry.h"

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

// Auto's choice: whether Winograd measured faster than im2col on this shape (bench_conv,
// 1 thread, CPU time, effective GFLOP/s Winograd vs im2col; ResNet at batch 8):
//   weights transformed once (inference forward): Winograd on every 3x3 stride-1 layer
//     with Cin, Cout >= 16 whose cached transform (36 Cin Cout floats, 4x the weights)
//     is at most 32 MiB: Darknet 208: 138 vs 112, 104: 200 vs 133, 52: 260 vs 144,
//     26: 241 vs 125; ResNet 28: 133 vs 112, 14: 121 vs 115, 7: 143 vs 116. The two
//     larger ones gain little for their memory (Darknet 13, 512 -> 1024: 75 MB each,
//     243 vs 215 at 2 threads; ResNet 4, 512 -> 512: 38 MB, 107 vs 105) and stay
//     im2col, as does the stem (Cin 3: 29 vs 81).
//   transform per call (training forward, backward-data): U must be rebuilt from W each
//     time, which needs enough tiles to amortise: Winograd for Cin, Cout >= 16 and at
//     least kMinTilesPerCall tiles in the batch (bench_conv, 2 threads, wall, effective
//     GFLOP/s of backward-data Winograd vs im2col, machine under some load, with the
//     block-wide transforms: Darknet 208: 303 vs 182, 104: 454 vs 233, 52: 484 vs 247;
//     ResNet at batch 8, 14 (128 tiles): 264 vs 197, 7 (32 tiles): 237 vs 195), im2col
//     below (ResNet 4, 8 tiles: 108 vs 193; Darknet 13, 16 tiles of 512 x 1024
//     channels: about 100 vs 220).
// Backward-weights needs no weight transform per call (only G^T Z G at the end), but its
// GEMMs' inner dimension is the tile count, and Z (36 Cout Cin floats) is read and written
// once per block: it has the same rule (Darknet 208: 322 vs 221, 104: 472 vs 256, 52:
// 525 vs 228; ResNet 14: 251 vs 216, 7: 226 vs 209; ResNet 4: 148 vs 202, Darknet 13:
// 158 vs 260).
constexpr int64_t kMinTilesPerCall = 32;
bool winograd_backward_weights_pays_off(const ConvGeometry& g);
constexpr int64_t kMaxCachedTransformFloats = int64_t{8} << 20;  // 32 MiB
bool winograd_pays_off(const ConvGeometry& g, bool transform_per_call);

// w: (Cout, Cin, 3, 3). Writes u: (36, Cout, Cin), or with flip the backward-data
// transform (36, Cin, Cout) of the flipped kernel.
void winograd_transform_weights(const float* w, int64_t Cout, int64_t Cin, bool flip, float* u);

// y = conv(x) + epilogue for a 3x3 stride-1 geometry g, from u = transform of W
// (36, g.Cout, g.Cin). x: (N, Cin, H, W); y: (N, Cout, Ho, Wo) overwritten.
void winograd_conv_forward(const ConvGeometry& g, const float* x, const float* u,
                           const ConvEpilogue& epilogue, float* y);

// dx of the 3x3 stride-1 geometry g from dy and u = flipped transform (36, Cin, Cout).
// dx: (N, Cin, H, W) overwritten.
void winograd_conv_backward_data(const ConvGeometry& g, const float* dy, const float* u, float* dx);

// dW (g.Cout, g.Cin, 3, 3) and db (g.Cout; may be null) of a 3x3 stride-1 geometry g,
// accumulated into, from x (N, Cin, H, W) and dy (N, Cout, Ho, Wo). block_tiles > 0 sets
// the tiles per block (tests: many blocks on small shapes); 0 sizes blocks by the cache.
void winograd_conv_backward_weights(const ConvGeometry& g, const float* x, const float* dy,
                                    float* dw, float* db, int64_t block_tiles = 0);

}  // namespace cullnet::nn
