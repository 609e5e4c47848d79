#include "nn/kernels/gemm.h"

// GCC 12 at -O1 (the sanitizer build) reports a false -Wuninitialized inside its own
// avx512fintrin.h (`__m512 __Y = __Y`) when inlining Eigen's GEMM packing.
#pragma GCC diagnostic ignored "-Wuninitialized"

#include <omp.h>

#include <Eigen/Core>
#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <type_traits>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "nn/tensor.h"

namespace cullnet::nn {

namespace {

// ---------------------------------------------------------------------------------------
// Switch

GemmKernel from_environment() {
  const char* env = std::getenv("CULLNET_GEMM");
  if (!env || !*env) return GemmKernel::Eigen;
  const std::string name = env;
  if (name == "eigen") return GemmKernel::Eigen;
  if (name == "eigen_product") return GemmKernel::EigenProduct;
  if (name == "packed") return GemmKernel::Packed;
  throw std::invalid_argument("CULLNET_GEMM: unknown GEMM kernel '" + name +
                              "' (expected eigen, eigen_product or packed)");
}

std::atomic<int>& override_slot() {
  static std::atomic<int> slot{-1};  // -1: the environment's choice
  return slot;
}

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

// ---------------------------------------------------------------------------------------
// Packed

constexpr int kMR = 8;         // micro-tile rows (A panel width)
constexpr int kNR = 48;        // micro-tile columns: three 16-float vectors
constexpr int64_t kKC = 128;   // K block: a B micro-panel (kKC x 48, 24 KiB) stays in L1
constexpr int64_t kMC = 128;   // A block rows: kMC x kKC (64 KiB) stays in L2
constexpr int64_t kNC = 3072;  // B block columns: kKC x kNC (1.5 MiB), L2
// K up to 2 kKC is one block: a short K (backward-weights over a small image) then
// passes over C once instead of twice.
int64_t block_k(int64_t K) {
  return K <= 2 * kKC ? K : kKC;
}
// Narrower products run on Eigen (see gemm.h).
constexpr int64_t kPackedMinColumns = 64;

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

#if defined(__AVX512F__)
// out[j out_ld + r] = src[r ld + j] for r, j < 8.
inline void transpose_8x8(const float* src, int64_t ld, float* out, int64_t out_ld) {
  __m256 r[8], t[8], u[8];
  for (int i = 0; i < 8; ++i) r[i] = _mm256_loadu_ps(src + i * ld);
  for (int i = 0; i < 4; ++i) {
    t[2 * i] = _mm256_unpacklo_ps(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm256_unpackhi_ps(r[2 * i], r[2 * i + 1]);
  }
  for (int i = 0; i < 2; ++i) {
    u[4 * i + 0] = _mm256_shuffle_ps(t[4 * i], t[4 * i + 2], 0x44);
    u[4 * i + 1] = _mm256_shuffle_ps(t[4 * i], t[4 * i + 2], 0xEE);
    u[4 * i + 2] = _mm256_shuffle_ps(t[4 * i + 1], t[4 * i + 3], 0x44);
    u[4 * i + 3] = _mm256_shuffle_ps(t[4 * i + 1], t[4 * i + 3], 0xEE);
  }
  for (int j = 0; j < 4; ++j) {
    _mm256_storeu_ps(out + j * out_ld, _mm256_permute2f128_ps(u[j], u[j + 4], 0x20));
    _mm256_storeu_ps(out + (j + 4) * out_ld, _mm256_permute2f128_ps(u[j], u[j + 4], 0x31));
  }
}
#endif

// A rows [i0, i0 + mc), columns [k0, k0 + kc) into panels of kMR rows: panel p holds
// ap[(p kc + k) kMR + r] = A(i0 + p kMR + r, k0 + k), zero past row i0 + mc.
void pack_a(const MatrixView& A, int64_t i0, int64_t mc, int64_t k0, int64_t kc, float* ap) {
  for (int64_t p = 0; p < mc; p += kMR) {
    const int rows = static_cast<int>(std::min<int64_t>(kMR, mc - p));
    float* dst = ap + p * kc;
    const float* src = A.data + (i0 + p) * A.rs + k0 * A.cs;
    int64_t k = 0;
#if defined(__AVX512F__)
    if (A.cs == 1 && rows == kMR)  // row-major: 8 x 8 blocks transposed in registers
      for (; k + 8 <= kc; k += 8) transpose_8x8(src + k, A.rs, dst + k * kMR, kMR);
#endif
    for (; k < kc; ++k)  // kMR read streams, one contiguous write
      for (int r = 0; r < rows; ++r) dst[k * kMR + r] = src[r * A.rs + k * A.cs];
    for (int r = rows; r < kMR; ++r)
      for (int64_t k = 0; k < kc; ++k) dst[k * kMR + r] = 0.f;
  }
}

// B rows [k0, k0 + kc), columns [j0, j0 + nc) into panels of kNR columns: panel q holds
// bp[(q kc + k) kNR + c] = B(k0 + k, j0 + q kNR + c), zero past column j0 + nc.
void pack_b(const MatrixView& B, int64_t k0, int64_t kc, int64_t j0, int64_t nc, float* bp) {
  for (int64_t q = 0; q < nc; q += kNR) {
    const int cols = static_cast<int>(std::min<int64_t>(kNR, nc - q));
    float* dst = bp + q * kc;
    const float* src = B.data + k0 * B.rs + (j0 + q) * B.cs;
    if (B.cs == 1) {  // row-major: kNR contiguous floats per k
      for (int64_t k = 0; k < kc; ++k) {
        const float* s = src + k * B.rs;
        float* d = dst + k * kNR;
        for (int c = 0; c < cols; ++c) d[c] = s[c];
        for (int c = cols; c < kNR; ++c) d[c] = 0.f;
      }
    } else {  // transposed: each column contiguous along k
      int c = 0;
#if defined(__AVX512F__)
      if (B.rs == 1)  // 8 x 8 blocks (8 columns, 8 k) transposed in registers
        for (; c + 8 <= cols; c += 8) {
          int64_t k = 0;
          for (; k + 8 <= kc; k += 8)
            transpose_8x8(src + c * B.cs + k, B.cs, dst + k * kNR + c, kNR);
          for (; k < kc; ++k)
            for (int j = c; j < c + 8; ++j) dst[k * kNR + j] = src[j * B.cs + k];
        }
#endif
      for (; c < cols; ++c)
        for (int64_t k = 0; k < kc; ++k) dst[k * kNR + c] = src[c * B.cs + k * B.rs];
      for (int64_t k = 0; k < kc; ++k)
        for (int c = cols; c < kNR; ++c) dst[k * kNR + c] = 0.f;
    }
  }
}

// C tile (m <= kMR rows, n <= kNR columns, leading dimension ldc) = or += the product of
// an A panel (kc x kMR) and a B panel (kc x kNR).
#if defined(__AVX512F__)
// NV = 1..3 vectors of 16 columns: narrow tiles (n <= 16, 32) skip the zero padding.
template <int NV>
void micro_kernel(int64_t kc, const float* ap, const float* bp, float* c, int64_t ldc, int m, int n,
                  bool accumulate) {
  __m512 acc[kMR][NV];
#pragma GCC unroll 8
  for (int r = 0; r < kMR; ++r)
#pragma GCC unroll 3
    for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_setzero_ps();
  for (int64_t k = 0; k < kc; ++k) {
    __m512 b[NV];
#pragma GCC unroll 3
    for (int v = 0; v < NV; ++v) b[v] = _mm512_load_ps(bp + 16 * v);
#pragma GCC unroll 8
    for (int r = 0; r < kMR; ++r) {
      const __m512 a = _mm512_set1_ps(ap[r]);
#pragma GCC unroll 3
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_fmadd_ps(a, b[v], acc[r][v]);
    }
    ap += kMR;
    bp += kNR;
  }
  __mmask16 mask[NV];
  for (int v = 0; v < NV; ++v) {
    const int width = std::clamp(n - 16 * v, 0, 16);
    mask[v] = static_cast<__mmask16>((1u << width) - 1u);
  }
  for (int r = 0; r < m; ++r) {
    float* row = c + r * ldc;
    for (int v = 0; v < NV; ++v) {
      __m512 out = acc[r][v];
      if (accumulate) out = _mm512_add_ps(out, _mm512_maskz_loadu_ps(mask[v], row + 16 * v));
      _mm512_mask_storeu_ps(row + 16 * v, mask[v], out);
    }
  }
}

void micro_tile(int64_t kc, const float* ap, const float* bp, float* c, int64_t ldc, int m, int n,
                bool accumulate) {
  if (n > 32)
    micro_kernel<3>(kc, ap, bp, c, ldc, m, n, accumulate);
  else if (n > 16)
    micro_kernel<2>(kc, ap, bp, c, ldc, m, n, accumulate);
  else
    micro_kernel<1>(kc, ap, bp, c, ldc, m, n, accumulate);
}
#else
void micro_tile(int64_t kc, const float* ap, const float* bp, float* c, int64_t ldc, int m, int n,
                bool accumulate) {
  float acc[kMR][kNR] = {};
  for (int64_t k = 0; k < kc; ++k, ap += kMR, bp += kNR)
    for (int r = 0; r < kMR; ++r)
      for (int j = 0; j < kNR; ++j) acc[r][j] += ap[r] * bp[j];
  for (int r = 0; r < m; ++r)
    for (int j = 0; j < n; ++j)
      c[r * ldc + j] = accumulate ? c[r * ldc + j] + acc[r][j] : acc[r][j];
}
#endif

// A is either packed on the fly from `A` (pre == null) or read from `pre`: A packed whole by
// pack_all_a, starting at row `row0` (a multiple of kMR) of an A with mpad padded rows.
void gemm_packed(int64_t M, int64_t N, int64_t K, const MatrixView& A, const float* pre,
                 int64_t row0, int64_t mpad, const MatrixView& B, float* C, int64_t ldc,
                 bool accumulate) {
  if (K == 0) {
    if (!accumulate)
      for (int64_t i = 0; i < M; ++i) std::fill(C + i * ldc, C + i * ldc + N, 0.f);
    return;
  }
  PackBuffers& buf = pack_buffers();
  const int64_t nc_max = std::min(kNC, (N + kNR - 1) / kNR * kNR);
  const int64_t mc_max = std::min(kMC, (M + kMR - 1) / kMR * kMR);
  const int64_t kb = block_k(K);
  float* bp = buf.get(buf.b, kb * nc_max);
  float* ap = pre ? nullptr : buf.get(buf.a, kb * mc_max);
  for (int64_t jc = 0; jc < N; jc += kNC) {
    const int64_t nc = std::min(kNC, N - jc);
    for (int64_t pc = 0; pc < K; pc += kb) {
      const int64_t kc = std::min(kb, K - pc);
      const bool acc = accumulate || pc > 0;
      pack_b(B, pc, kc, jc, nc, bp);
      for (int64_t ic = 0; ic < M; ic += kMC) {
        const int64_t mc = std::min(kMC, M - ic);
        const float* a = pre ? pre + pc * mpad + (row0 + ic) * kc : ap;
        if (!pre) pack_a(A, ic, mc, pc, kc, ap);
        for (int64_t jr = 0; jr < nc; jr += kNR)
          for (int64_t ir = 0; ir < mc; ir += kMR)
            micro_tile(kc, a + ir * kc, bp + jr * kc, C + (ic + ir) * ldc + jc + jr, ldc,
                       static_cast<int>(std::min<int64_t>(kMR, mc - ir)),
                       static_cast<int>(std::min<int64_t>(kNR, nc - jr)), acc);
      }
    }
  }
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
static_assert(8 % Traits::nr == 0, "PreparedA row ranges start at multiples of 8");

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
// every product (fresh pages each time once glibc hands large blocks back: 123-226 page
// faults per KPN training step).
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
  switch (k) {
    case GemmKernel::Eigen:
      return "eigen";
    case GemmKernel::EigenProduct:
      return "eigen_product";
    case GemmKernel::Packed:
      return "packed";
  }
  return "?";
}

GemmKernel default_gemm_kernel() {
  static const GemmKernel env = from_environment();
  const int o = override_slot().load();
  return o < 0 ? env : static_cast<GemmKernel>(o);
}

void set_gemm_kernel(GemmKernel k) {
  override_slot().store(static_cast<int>(k));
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
  else if (kernel == GemmKernel::Eigen || N < kPackedMinColumns)
    gemm_eigen_unprepared(M, N, K, A, B, C, ldc, accumulate);
  else
    gemm_packed(M, N, K, A, nullptr, 0, 0, B, C, ldc, accumulate);
}

int64_t PreparedA::packed_floats(int64_t M, int64_t K) {
  return (M + kMR - 1) / kMR * kMR * K;
}

void PreparedA::prepare(GemmKernel kernel, int64_t M, int64_t K, MatrixView A, float* storage,
                        int64_t columns, int64_t uses) {
  if (kernel == GemmKernel::Packed && columns < kPackedMinColumns) kernel = GemmKernel::Eigen;
  kernel_ = kernel;
  M_ = M;
  K_ = K;
  A_ = A;
  packed_ = nullptr;
  if (kernel == GemmKernel::EigenProduct || uses < 2) return;  // Packed: packs per product
  packed_ = storage;
  if (kernel == GemmKernel::Eigen) {
    EIndex k, m, n;
    eigen_blocking(K, columns, M, k, m, n);
    kc_ = k;
    if (K > 0) eigen_prepare(A, M, K, kc_, storage);
    return;
  }
  const int64_t mpad = (M + kMR - 1) / kMR * kMR, panels = mpad / kMR;
  const int64_t kb = block_k(K), blocks = (K + kb - 1) / kb;
  // The blocks along K hold pc mpad + (panel kMR) kc floats before them (see gemm_packed).
#pragma omp parallel for schedule(static) if (!omp_in_parallel() && blocks * panels > 1)
  for (int64_t task = 0; task < blocks * panels; ++task) {
    const int64_t pc = task / panels * kb, p = task % panels * kMR;
    const int64_t kc = std::min(kb, K - pc);
    pack_a(A, p, std::min<int64_t>(kMR, M - p), pc, kc, storage + pc * mpad + p * kc);
  }
}

namespace {

void check_rows(const PreparedA& a, int64_t row0, int64_t rows, bool packed) {
  if (row0 < 0 || row0 + rows > a.rows() || (packed && row0 % kMR != 0))
    throw std::invalid_argument("gemm: rows [" + std::to_string(row0) + ", " +
                                std::to_string(row0 + rows) + ") of a prepared A with " +
                                std::to_string(a.rows()) + " rows (start a multiple of 8)");
}

}  // namespace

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
  if (!a.packed_ || N < kPackedMinColumns) {
    const MatrixView sub{a.A_.data + row0 * a.A_.rs, a.A_.rs, a.A_.cs};
    gemm(a.kernel_, rows, N, a.K_, sub, B, C, ldc, accumulate);
    return;
  }
  gemm_packed(rows, N, a.K_, a.A_, a.packed_, row0, (a.M_ + kMR - 1) / kMR * kMR, B, C, ldc,
              accumulate);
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
