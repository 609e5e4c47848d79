// Single-threaded float GEMM for the conv kernels: C (M, N) = A (M, K) B (K, N), or
// C += A B, with A and B given as strided views so that transposed operands need no copy.
// C is row-major with leading dimension ldc. Callers partition work over threads.
//
// Two implementations behind one switch (GemmKernel):
//   Eigen   Eigen's own product on Eigen::Map views (the reference the tests compare to).
//   Packed  our blocked GEMM: A packed into 8-row panels, B into 48-column panels (zero
//           padded), an 8 x 48 AVX-512 micro-kernel holding C in 24 registers; blocks of
//           kc = 128 along K (192 and 256 measured 0-25 % slower; K <= 256 is one block),
//           A blocks of mc = 128 rows (L2), B blocks of nc <= 3072 columns (L2). The
//           micro-kernel and the 8 x 8 packing transposes are the only intrinsics; without
//           AVX-512 a plain-loop kernel of the same shape runs. Products with N < 64
//           columns run on Eigen even here: with 16-float vectors their column tails
//           (N = 16, 49: Winograd tiles of 13x13 and 26x26 images) waste lanes, and Eigen
//           measured 1.4-1.8x faster on them (1 thread, (512 x 256) x (256 x 49),
//           (1024 x 512) x (512 x 16)); from N = 96 on the packed kernel is faster.
// The process-wide choice is Eigen -- the design's "im2col GEMM on Eigen" -- unless the
// environment variable CULLNET_GEMM says "packed" (read once; any other value than "eigen"
// or "packed" is an error), or set_gemm_kernel() overrides it. Packed is faster on single
// products (1 thread: 135-165 vs 110-140 GFLOP/s), but on the quiet 2-core machine the
// Darknet-53 FPN conv sum at 416 took the same 234 ms with either (im2col only: 303 vs
// 315 ms), so it stays opt-in.
//
// Error: both sum each C element over K in float; Packed sums in blocks of 128 along K,
// so results differ from Eigen's in the last bits only (tests/nn/gemm_test.cpp: 1e-5
// relative to the largest |C| against a double triple loop, K <= 400; the conv tests
// cover K up to 4608).
#pragma once

#include <cstdint>
#include <string>

namespace cullnet::nn {

// Element (i, j) of a matrix view is data[i rs + j cs].
struct MatrixView {
  const float* data;
  int64_t rs, cs;

  static MatrixView row_major(const float* p, int64_t ld) { return {p, ld, 1}; }
  // The transpose of the row-major matrix at p with leading dimension ld.
  static MatrixView transposed(const float* p, int64_t ld) { return {p, 1, ld}; }
};

enum class GemmKernel { Eigen, Packed };

std::string to_string(GemmKernel k);
// The process-wide kernel (see above). Thread-safe.
GemmKernel default_gemm_kernel();
void set_gemm_kernel(GemmKernel k);

// C = A B (accumulate false) or C += A B (true) with the process-wide kernel.
void gemm(int64_t M, int64_t N, int64_t K, MatrixView A, MatrixView B, float* C, int64_t ldc,
          bool accumulate);
// The same with an explicit kernel.
void gemm(GemmKernel kernel, int64_t M, int64_t N, int64_t K, MatrixView A, MatrixView B, float* C,
          int64_t ldc, bool accumulate);

// A left operand prepared once for many products with it (all bands of one conv call, all
// blocks of one Winograd call): with the Packed kernel A is packed whole into caller-owned
// storage of packed_floats(M, K) floats (in parallel when called outside a parallel
// region), so the products skip packing A; with Eigen it just keeps the view. The view's
// memory and the storage must outlive the products.
class PreparedA {
 public:
  static int64_t packed_floats(int64_t M, int64_t K);
  // `columns`: the N of the products that follow; below 64 A stays unpacked (they run on
  // Eigen, see above).
  void prepare(GemmKernel kernel, int64_t M, int64_t K, MatrixView A, float* storage,
               int64_t columns);

 private:
  friend void gemm(const PreparedA&, int64_t, int64_t, int64_t, MatrixView, float*, int64_t, bool);
  GemmKernel kernel_ = GemmKernel::Eigen;
  int64_t M_ = 0, K_ = 0;
  MatrixView A_{nullptr, 0, 0};
  const float* packed_ = nullptr;
};

// C (rows, N) = or += A(row0 : row0 + rows, :) B. With a packed A, row0 must be a multiple of
// 8 (std::invalid_argument otherwise).
void gemm(const PreparedA& a, int64_t row0, int64_t rows, int64_t N, MatrixView B, float* C,
          int64_t ldc, bool accumulate);

}  // namespace cullnet::nn
