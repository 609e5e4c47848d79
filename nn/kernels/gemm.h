// Single-threaded float GEMM for the conv kernels: C (M, N) = A (M, K) B (K, N), or
// C += A B, with A and B given as strided views so that transposed operands need no copy.
// C is row-major with leading dimension ldc. Callers partition work over threads.
//
// Two implementations behind one switch (GemmKernel; CULLNET_GEMM, nn/switches.h):
//   Eigen         Eigen's own packing routines and micro-kernel (gemm_pack_lhs/rhs,
//                 gebp_kernel, with Eigen's cache blocking), driven by a blocking loop
//                 of ours so that a PreparedA is packed once for all products with it:
//                 Eigen's product expression packs both operands again in every product
//                 (see docs/kernels.md, "GEMM A packed once per call"). The default.
//                 Plain gemm() calls (no PreparedA) run Eigen's own sequential loop, but
//                 with packing buffers kept per thread, so that no product allocates
//                 (docs/kernels.md, "GEMM per-thread packing buffers").
//   EigenProduct  Eigen's product expression on Eigen::Map views: the plain version,
//                 every operand packed per product; the reference the tests compare to.
// The design binds the GEMM to Eigen.
//
// Error: both sum each C element over K in float, in blocks along K (Eigen's kc), so
// results differ in the last bits only (tests/nn/gemm_test.cpp: 1e-5 relative to the
// largest |C| against a double triple loop, K <= 400; the conv tests cover K up to 4608).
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

// In the order of gemm_switch()'s values (nn/switches.h).
enum class GemmKernel { Eigen, EigenProduct };

std::string to_string(GemmKernel k);
// The process-wide kernel (see above). Thread-safe.
GemmKernel default_gemm_kernel();
// Overrides the environment's choice.
void set_gemm_kernel(GemmKernel k);

// C = A B (accumulate false) or C += A B (true) with the process-wide kernel.
void gemm(int64_t M, int64_t N, int64_t K, MatrixView A, MatrixView B, float* C, int64_t ldc,
          bool accumulate);
// The same with an explicit kernel.
void gemm(GemmKernel kernel, int64_t M, int64_t N, int64_t K, MatrixView A, MatrixView B, float* C,
          int64_t ldc, bool accumulate);

// A right operand B (K x N) that is never stored whole: pack() writes one block of it
// straight into the Eigen kernel's packed layout. im2col's column matrix gathered from the
// image this way (conv_im2col.cpp) is neither written out nor read back by the packing
// (docs/kernels.md, "im2col forward gathered into packed blocks").
// The layout (Eigen's panels of B^T): the block's nc columns form panels, the first of
// width b_panel_width(nc), the next b_panel_width(nc - that width), ...; the panel that
// starts at block column j and is w wide holds B(k0 + k, j0 + j + c) at out[j kc + k w + c].
class BlockSource {
 public:
  virtual void pack(int64_t k0, int64_t kc, int64_t j0, int64_t nc, float* out) const = 0;

 protected:
  ~BlockSource() = default;
};
// The width of the next panel with `remaining` columns of a block left: the widest of
// Eigen's lhs panel widths (3, 2 and 1 packets as far as its mr goes, half and quarter
// packets, 1) that fits; 48, 32, 16, 8, 4, 1 with AVX-512, 8, 4, 1 with plain SSE.
int64_t b_panel_width(int64_t remaining);

// A left operand prepared once for many products with it (all bands of one conv call, all
// blocks of one Winograd call): with Eigen, A is packed whole (in the kernel's own panel
// layout) into caller-owned storage of packed_floats(M, K) floats, in parallel
// when called outside a parallel region, so the products skip packing A; with
// EigenProduct it just keeps the view. The view's memory and the storage must outlive the
// products.
class PreparedA {
 public:
  static int64_t packed_floats(int64_t M, int64_t K);
  // `columns`: the N of the products that follow (Eigen picks its blocking from it).
  // `uses`: how many products will read each row of A. Below 2, A stays a view and each
  // product packs its rows itself (Eigen's own loop, as a plain gemm()): packing all of A
  // up front for one use is an extra pass over it (docs/kernels.md, "GEMM one-use A stays
  // unpacked").
  void prepare(GemmKernel kernel, int64_t M, int64_t K, MatrixView A, float* storage,
               int64_t columns, int64_t uses);
  // Sets this up as prepare(GemmKernel::Eigen, M, K, ., storage, columns, 2) would, but
  // packs nothing: the caller then writes every A(r, k) to storage[packed_offset(r, k)]
  // before the products (the Winograd weight transform writes its U(xi) so, instead of a
  // plain copy that is packed afterwards).
  void adopt_eigen(int64_t M, int64_t K, float* storage, int64_t columns);
  // Where A(r, k) is in the storage of an A packed for the Eigen kernel (prepare() with
  // uses >= 2, or adopt_eigen()).
  int64_t packed_offset(int64_t r, int64_t k) const;
  int64_t rows() const { return M_; }
  int64_t depth() const { return K_; }
  // Whether the products read only the storage (Eigen with uses >= 2): then A's own
  // memory may be released.
  bool self_contained() const { return packed_ && kernel_ == GemmKernel::Eigen; }

 private:
  friend void gemm(const PreparedA&, int64_t, int64_t, int64_t, MatrixView, float*, int64_t, bool);
  friend void gemm(const PreparedA&, int64_t, int64_t, int64_t, const BlockSource&, float*, int64_t,
                   bool);
  GemmKernel kernel_ = GemmKernel::Eigen;
  int64_t M_ = 0, K_ = 0;
  int64_t kc_ = 0;  // Eigen: the K block the packing used
  MatrixView A_{nullptr, 0, 0};
  const float* packed_ = nullptr;
};

// C (rows, N) = or += A(row0 : row0 + rows, :) B. With a packed A, row0 must be a multiple
// of 8 (std::invalid_argument otherwise).
void gemm(const PreparedA& a, int64_t row0, int64_t rows, int64_t N, MatrixView B, float* C,
          int64_t ldc, bool accumulate);

// C (rows, N) = or += A(row0 : row0 + rows, :) B with B from a source. A must be
// self_contained() (std::invalid_argument otherwise).
void gemm(const PreparedA& a, int64_t row0, int64_t rows, int64_t N, const BlockSource& B, float* C,
          int64_t ldc, bool accumulate);

}  // namespace cullnet::nn
