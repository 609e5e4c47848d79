#include "nn/kernels/gemm.h"

// GCC 12 at -O1 (the sanitizer build) reports a false -Wuninitialized inside its own
// avx512fintrin.h (`__m512 __Y = __Y`) when inlining Eigen's GEMM packing.
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <omp.h>

#include <Eigen/Core>
#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <type_traits>

#include "nn/switches.h"
#include "nn/tensor.h"

namespace cullnet::nn {

namespace {

// ---------------------------------------------------------------------------------------
// Eigen

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstMap = Eigen::Map<const RowMatrix, Eigen::Unaligned, Eigen::OuterStride<>>;
using Map = Eigen::Map<RowMatrix, Eigen::Unaligned, Eigen::OuterStride<>>;

// Calls fn with an Eigen expression of the rows x cols view v (row-major or transposed).
template <class Fn>
void with_eigen(const MatrixView& v, int64_t rows, int64_t cols, Fn&& fn) {
  if (v.cs == 1)
    fn(ConstMap(v.data, rows, cols, Eigen::OuterStride<>(v.rs)));
  else if (v.rs == 1)
    fn(ConstMap(v.data, cols, rows, Eigen::OuterStride<>(v.cs)).transpose());
  else
    throw std::invalid_argument("gemm: a view needs unit row or column stride");
}

void gemm_eigen(int64_t M, int64_t N, int64_t K, const MatrixView& A, const MatrixView& B, float* C,
                int64_t ldc, bool accumulate) {
  Map c(C, M, N, Eigen::OuterStride<>(ldc));
  with_eigen(A, M, K, [&](const auto& a) {
    with_eigen(B, K, N, [&](const auto& b) {
      if (accumulate)
        c.noalias() += a * b;
      else
        c.noalias() = a * b;
    });
  });
}

// Per-thread packing buffers, reused across calls (huge pages via Tensor when large).
struct PackBuffers {
  Tensor a, b;
  float* get(Tensor& t, int64_t floats) {
    if (t.numel() < floats) t.resize({floats});
    return t.data();
  }
};

PackBuffers& pack_buffers() {
  thread_local PackBuffers buffers;
  return buffers;
}

// ---------------------------------------------------------------------------------------
// Eigen's kernels under our blocking loop (GemmKernel::Eigen with a PreparedA)
//
// For the row-major C = A B, Eigen works on the column-major C^T = B^T A^T, as its product
// expression does for a row-major destination: Eigen's "lhs" is B^T (N x K), its "rhs" A^T
// (K x M). A prepared A is packed by gemm_pack_rhs once, block by block along K: block k2
// (kc deep, the last one shorter) at storage + k2 M holds A^T(k2 : k2 + kc, 0 : M) in
// Eigen's panels of nr columns, column j at offset j kc within the block, so rows [r, ...)
// of A with r a multiple of nr start at storage + k2 M + r kc. Each product packs its B^T
// block (gemm_pack_lhs, mc x kc) and runs gebp_kernel on it against the prepared panels.

namespace ei = Eigen::internal;
using EIndex = Eigen::Index;
using Traits = ei::gebp_traits<float, float>;
template <int Order>
using EigenMapper = ei::const_blas_data_mapper<float, EIndex, Order>;
using ResultMapper = ei::blas_data_mapper<float, EIndex, Eigen::ColMajor, Eigen::Unaligned, 1>;
using Gebp =
    ei::gebp_kernel<float, float, EIndex, ResultMapper, Traits::mr, Traits::nr, false, false>;

// Calls fn(mapper) with the transpose of view v as an Eigen mapper of the storage order it
// has: v (R x C) row-major with leading dimension ld is v^T column-major with the same ld.
template <class Fn>
void with_transposed_mapper(const MatrixView& v, Fn&& fn) {
  if (v.cs == 1)
    fn(EigenMapper<Eigen::ColMajor>(v.data, v.rs));
  else if (v.rs == 1)
    fn(EigenMapper<Eigen::RowMajor>(v.data, v.cs));
  else
    throw std::invalid_argument("gemm: a view needs unit row or column stride");
}

template <class Mapper>
struct mapper_order;
template <int Order>
struct mapper_order<EigenMapper<Order>> {
  static constexpr int value = Order;
};

// Eigen's cache blocking for (N x K) (K x M) on one thread: k (kc), m (mc), n (nc).
void eigen_blocking(int64_t K, int64_t N, int64_t M, EIndex& k, EIndex& m, EIndex& n) {
  k = std::max<int64_t>(K, 1);
  m = std::max<int64_t>(N, 1);
  n = std::max<int64_t>(M, 1);
  ei::computeProductBlockingSizes<float, float>(k, m, n, EIndex{1});
}

// Packs A (M x K) as described above into storage, with K blocks of kc.
void eigen_prepare(const MatrixView& A, int64_t M, int64_t K, int64_t kc, float* storage) {
  constexpr int64_t kColumnsPerTask = 64;  // a multiple of nr
  const int64_t blocks = (K + kc - 1) / kc, chunks = (M + kColumnsPerTask - 1) / kColumnsPerTask;
  with_transposed_mapper(A, [&](const auto& rhs) {
    constexpr int kOrder = mapper_order<std::decay_t<decltype(rhs)>>::value;
    ei::gemm_pack_rhs<float, EIndex, EigenMapper<kOrder>, Traits::nr, kOrder> pack_rhs;
#pragma omp parallel for schedule(static) if (!omp_in_parallel() && blocks * chunks > 1)
    for (int64_t task = 0; task < blocks * chunks; ++task) {
      const int64_t k2 = task / chunks * kc, j0 = task % chunks * kColumnsPerTask;
      const int64_t akc = std::min(kc, K - k2), cols = std::min(kColumnsPerTask, M - j0);
      pack_rhs(storage + k2 * M + j0 * akc, rhs.getSubMapper(k2, j0), akc, cols);
    }
  });
}

// Eigen's sequential GEMM loop (general_matrix_matrix_product) for C (rows, N) = or += A B
// as C^T = B^T A^T, on blocks of kc along K, mc along N and nc along rows:
// pack_b(k2, akc, i2, amc, block) writes B^T's block in gemm_pack_lhs's layout into this
// thread's buffer, a_panels(k2, akc, j2, anc, i2) returns A^T's block in gemm_pack_rhs's
// layout. C is zeroed block by block just before the kernel first reads it.
template <class PackB, class APanels>
void gebp_loop(int64_t rows, int64_t N, int64_t K, int64_t kc, int64_t mc, int64_t nc,
               PackB&& pack_b, APanels&& a_panels, float* C, int64_t ldc, bool accumulate) {
  const auto zero = [&](int64_t j0, int64_t cols) {
    for (int64_t i = 0; i < rows; ++i) std::fill(C + i * ldc + j0, C + i * ldc + j0 + cols, 0.f);
  };
  if (K == 0) {
    if (!accumulate) zero(0, N);
    return;
  }
  PackBuffers& buf = pack_buffers();
  float* block_b = buf.get(buf.a, kc * mc);  // B^T's block, Eigen's "blockA"
  const ResultMapper result(C, ldc);
  Gebp gebp;
  for (int64_t i2 = 0; i2 < N; i2 += mc) {
    const int64_t amc = std::min<int64_t>(mc, N - i2);
    if (!accumulate) zero(i2, amc);  // just before the kernel reads it: still in cache
    for (int64_t k2 = 0; k2 < K; k2 += kc) {
      const int64_t akc = std::min(kc, K - k2);
      pack_b(k2, akc, i2, amc, block_b);
      for (int64_t j2 = 0; j2 < rows; j2 += nc) {
        const int64_t anc = std::min<int64_t>(nc, rows - j2);
        gebp(result.getSubMapper(i2, j2), block_b, a_panels(k2, akc, j2, anc, i2), amc, akc, anc,
             1.f);
      }
    }
  }
}

// gebp_loop with B^T's blocks packed from a view.
template <class APanels>
void gebp_loop_view(int64_t rows, int64_t N, int64_t K, int64_t kc, int64_t mc, int64_t nc,
                    const MatrixView& B, APanels&& a_panels, float* C, int64_t ldc,
                    bool accumulate) {
  with_transposed_mapper(B, [&](const auto& lhs) {
    constexpr int kOrder = mapper_order<std::decay_t<decltype(lhs)>>::value;
    ei::gemm_pack_lhs<float, EIndex, EigenMapper<kOrder>, Traits::mr, Traits::LhsProgress,
                      typename Traits::LhsPacket4Packing, kOrder>
        pack_lhs;
    gebp_loop(
        rows, N, K, kc, mc, nc,
        [&](int64_t k2, int64_t akc, int64_t i2, int64_t amc, float* block) {
          pack_lhs(block, lhs.getSubMapper(i2, k2), akc, amc);
        },
        a_panels, C, ldc, accumulate);
  });
}

// C (rows, N) = or += A(row0 : row0 + rows, :) B with A prepared by eigen_prepare (M rows in
// all, K blocks of kc), B from a view or a BlockSource (pack_b).
template <class BOperand>
void gemm_eigen_prepared(const float* packed, int64_t M, int64_t K, int64_t kc, int64_t row0,
                         int64_t rows, int64_t N, BOperand&& B, float* C, int64_t ldc,
                         bool accumulate) {
  EIndex k, mc, nc;
  eigen_blocking(kc, N, rows, k, mc, nc);
  mc = std::min<EIndex>(mc, N);
  nc = std::max<EIndex>(Traits::nr, nc / Traits::nr * Traits::nr);
  const auto a_panels = [&](int64_t k2, int64_t akc, int64_t j2, int64_t, int64_t) {
    return packed + k2 * M + (row0 + j2) * akc;
  };
  if constexpr (std::is_same_v<std::decay_t<BOperand>, MatrixView>)
    gebp_loop_view(rows, N, K, kc, mc, nc, B, a_panels, C, ldc, accumulate);
  else
    gebp_loop(rows, N, K, kc, mc, nc, B, a_panels, C, ldc, accumulate);
}

// C (M, N) = or += A B with neither operand prepared: Eigen's loop as its product
// expression runs it, but with the packing buffers kept per thread instead of allocated in
// every product, whose pages fault afresh once glibc hands large blocks back to the OS
// (docs/kernels.md, "GEMM per-thread packing buffers").
void gemm_eigen_unprepared(int64_t M, int64_t N, int64_t K, const MatrixView& A,
                           const MatrixView& B, float* C, int64_t ldc, bool accumulate) {
  EIndex kc, mc, nc;
  eigen_blocking(K, N, M, kc, mc, nc);
  mc = std::min<EIndex>(mc, N);
  nc = std::min<EIndex>(nc, M);
  PackBuffers& buf = pack_buffers();
  float* block_a = buf.get(buf.b, kc * nc);  // A^T's block, Eigen's "blockB"
  // As Eigen does: A^T's block is packed once when it is all of A^T (one K and one M block).
  const bool pack_a_once = mc != N && kc == K && nc == M;
  with_transposed_mapper(A, [&](const auto& rhs) {
    constexpr int kOrder = mapper_order<std::decay_t<decltype(rhs)>>::value;
    ei::gemm_pack_rhs<float, EIndex, EigenMapper<kOrder>, Traits::nr, kOrder> pack_rhs;
    gebp_loop_view(
        M, N, K, kc, mc, nc, B,
        [&](int64_t k2, int64_t akc, int64_t j2, int64_t anc, int64_t i2) {
          if (!pack_a_once || i2 == 0) pack_rhs(block_a, rhs.getSubMapper(k2, j2), akc, anc);
          return static_cast<const float*>(block_a);
        },
        C, ldc, accumulate);
  });
}

}  // namespace

std::string to_string(GemmKernel k) {
  return gemm_switch().values().at(static_cast<size_t>(k));
}

GemmKernel default_gemm_kernel() {
  return static_cast<GemmKernel>(gemm_switch().index());
}

void set_gemm_kernel(GemmKernel k) {
  gemm_switch().set(static_cast<int>(k));
}

void gemm(int64_t M, int64_t N, int64_t K, MatrixView A, MatrixView B, float* C, int64_t ldc,
          bool accumulate) {
  gemm(default_gemm_kernel(), M, N, K, A, B, C, ldc, accumulate);
}

void gemm(GemmKernel kernel, int64_t M, int64_t N, int64_t K, MatrixView A, MatrixView B, float* C,
          int64_t ldc, bool accumulate) {
  if (M <= 0 || N <= 0) return;
  if (kernel == GemmKernel::EigenProduct)
    gemm_eigen(M, N, K, A, B, C, ldc, accumulate);
  else
    gemm_eigen_unprepared(M, N, K, A, B, C, ldc, accumulate);
}

void PreparedA::prepare(GemmKernel kernel, int64_t M, int64_t K, MatrixView A, float* storage,
                        int64_t columns, int64_t uses) {
  kernel_ = kernel;
  M_ = M;
  K_ = K;
  A_ = A;
  packed_ = nullptr;
  if (kernel == GemmKernel::EigenProduct || uses < 2) return;
  packed_ = storage;
  EIndex k, m, n;
  eigen_blocking(K, columns, M, k, m, n);
  kc_ = k;
  if (K > 0) eigen_prepare(A, M, K, kc_, storage);
}

namespace {

// Packed row ranges start at multiples of this (a multiple of Eigen's nr).
constexpr int64_t kRowAlign = 8;
static_assert(kRowAlign % Traits::nr == 0, "PreparedA row ranges start at multiples of nr");

void check_rows(const PreparedA& a, int64_t row0, int64_t rows, bool packed) {
  if (row0 < 0 || row0 + rows > a.rows() || (packed && row0 % kRowAlign != 0))
    throw std::invalid_argument("gemm: rows [" + std::to_string(row0) + ", " +
                                std::to_string(row0 + rows) + ") of a prepared A with " +
                                std::to_string(a.rows()) + " rows (start a multiple of 8)");
}

}  // namespace

// eigen_prepare needs M K floats; the rows are rounded up to kRowAlign so that operands laid
// out back to back (Winograd's 36 U(xi)) start at the offsets they always had.
int64_t PreparedA::packed_floats(int64_t M, int64_t K) {
  return (M + kRowAlign - 1) / kRowAlign * kRowAlign * K;
}

void PreparedA::adopt_eigen(int64_t M, int64_t K, float* storage, int64_t columns) {
  kernel_ = GemmKernel::Eigen;
  M_ = M;
  K_ = K;
  A_ = MatrixView{nullptr, 0, 0};
  packed_ = storage;
  EIndex k, m, n;
  eigen_blocking(K, columns, M, k, m, n);
  kc_ = k;
}

int64_t PreparedA::packed_offset(int64_t r, int64_t k) const {
  // eigen_prepare's layout: K block k2 at k2 M; in it, A's rows in panels of nr (column
  // panels of A^T), row r of panel j (r - j < nr) at j akc + (k - k2) nr + (r - j); the
  // rows past the last full panel one by one, row r at r akc + (k - k2).
  constexpr int64_t nr = Traits::nr;
  const int64_t k2 = k / kc_ * kc_, akc = std::min(kc_, K_ - k2), full = M_ / nr * nr;
  const int64_t in_block =
      r < full ? r / nr * nr * akc + (k - k2) * nr + r % nr : r * akc + (k - k2);
  return k2 * M_ + in_block;
}

void gemm(const PreparedA& a, int64_t row0, int64_t rows, int64_t N, MatrixView B, float* C,
          int64_t ldc, bool accumulate) {
  if (rows <= 0 || N <= 0) return;
  check_rows(a, row0, rows, a.packed_ != nullptr);
  if (a.kernel_ == GemmKernel::Eigen && a.packed_) {
    gemm_eigen_prepared(a.packed_, a.M_, a.K_, a.kc_, row0, rows, N, B, C, ldc, accumulate);
    return;
  }
  const MatrixView sub{a.A_.data + row0 * a.A_.rs, a.A_.rs, a.A_.cs};
  gemm(a.kernel_, rows, N, a.K_, sub, B, C, ldc, accumulate);
}

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"  // packet types as template arguments
int64_t b_panel_width(int64_t remaining) {
  using Packet = typename Traits::LhsPacket4Packing;
  constexpr int64_t kPacket = ei::unpacket_traits<Packet>::size;
  using Half = typename ei::unpacket_traits<Packet>::half;
  constexpr int64_t kHalf = ei::unpacket_traits<Half>::size;
  constexpr int64_t kQuarter = ei::unpacket_traits<typename ei::unpacket_traits<Half>::half>::size;
  static_assert(Traits::mr >= kPacket && Traits::mr <= 3 * kPacket && Traits::mr % kPacket == 0,
                "gemm_pack_lhs packs panels of 1 to 3 packets");
  // gemm_pack_lhs (ColMajor): 3, 2, 1 packets as far as mr allows (3 with AVX-512 or FMA,
  // 2 with plain SSE or AVX), then a half and a quarter packet where they are smaller than
  // the one before, then single rows.
  for (const int64_t w : {3 * kPacket, 2 * kPacket, kPacket})
    if (Traits::mr >= w && remaining >= w) return w;
  if (kHalf < kPacket && remaining >= kHalf) return kHalf;
  if (kQuarter < kHalf && remaining >= kQuarter) return kQuarter;
  return 1;
}
#pragma GCC diagnostic pop

void gemm(const PreparedA& a, int64_t row0, int64_t rows, int64_t N, const BlockSource& B, float* C,
          int64_t ldc, bool accumulate) {
  if (!a.self_contained())
    throw std::invalid_argument("gemm: a BlockSource needs an A packed for the Eigen kernel");
  if (rows <= 0 || N <= 0) return;
  check_rows(a, row0, rows, true);
  gemm_eigen_prepared(
      a.packed_, a.M_, a.K_, a.kc_, row0, rows, N,
      [&](int64_t k2, int64_t akc, int64_t i2, int64_t amc, float* block) {
        B.pack(k2, akc, i2, amc, block);
      },
      C, ldc, accumulate);
}

}  // namespace cullnet::nn
