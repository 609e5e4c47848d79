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
// When it runs: winograd_policy.h.
//
// Error: the transforms' constants (1/4, 1/6, 1/24, 8, ...) cost about two decimal digits
// against direct float convolution; the tests bound the error (tests/nn/conv_test_util.h):
// 5e-4 of the largest output for forward and backward-data, 1e-4 for backward-weights,
// whose sum over all tiles averages the rounding (docs/kernels.md, "Winograd error").
#pragma once

#include <array>

#include "nn/kernels/conv_epilogue.h"
#include "nn/kernels/conv_geometry.h"
#include "nn/kernels/gemm.h"

namespace cullnet::nn {

constexpr int kWinogradTile = 4;           // m: output tile side
constexpr int kWinogradInput = 6;          // m + r - 1: input tile side
constexpr int kWinogradPositions = 6 * 6;  // GEMMs per chunk

// w: (Cout, Cin, 3, 3). Writes u: (36, Cout, Cin), or with flip the backward-data
// transform (36, Cin, Cout) of the flipped kernel.
void winograd_transform_weights(const float* w, int64_t Cout, int64_t Cin, bool flip, float* u);

// The 36 U(xi) (Cout, Cin) as GEMM operands.
using PreparedU = std::array<PreparedA, kWinogradPositions>;

// Floats of storage that winograd_prepare_transforms needs for g.
int64_t winograd_prepared_floats(const ConvGeometry& g);
// Packs u (36, g.Cout, g.Cin) for the GEMM kernel `kernel` into storage, for forwards on g
// (any batch; the blocking only tunes it), so that forwards given `prepared` skip packing U
// (inference: Conv2d). With GemmKernel::Eigen the forwards then read only storage.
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
// As fast as a plain U packed afterwards, and the layers keep no transform between calls,
// which lowers the training peak memory (docs/kernels.md, "Winograd transform into the
// packed layout").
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
