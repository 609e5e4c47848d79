// The conv GEMM (nn/kernels/gemm.h): both kernels against a double triple loop on odd
// shapes, tails past Eigen's 48-wide and 4-wide micro-kernels and its blocking under our
// loop (its kc, mc and nc blocks: kc = 608 at K = 1300, mc = 432 at N = 1000, nc = 20 at
// M = 130 on this machine's caches), row-major and transposed views with leading
// dimensions larger than the width, C = AB and C += AB;
// and PreparedA (packed once, products on row ranges), with B as a view or as a
// BlockSource (packed block by block by the caller, as the fused im2col does).
//
// Bound: max |C - C_ref| / max |C_ref| < 1e-5 (float sums over K <= 400 of products of
// values in [-1, 1]; a dropped k step or a wrong tail column is off by ~1e-2 or more).
#include "nn/kernels/gemm.h"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "tests/nn/gradcheck.h"

namespace cullnet::test {
namespace {

using nn::GemmKernel;
using nn::MatrixView;

struct GemmCase {
  const char* name;
  int64_t M, N, K;
  bool a_transposed, b_transposed, accumulate;
};

const GemmCase kCases[] = {
    {"one_by_one", 1, 1, 1, false, false, false},
    {"tiny_odd", 7, 5, 3, false, false, true},
    {"exact_micro_tile", 8, 48, 192, false, false, false},
    {"tails_past_every_tile", 9, 97, 193, false, false, true},
    {"narrow_n_49", 33, 49, 70, false, false, false},
    {"n_64", 16, 64, 5, false, false, false},
    {"mc_and_kc_blocks", 130, 100, 400, false, false, true},
    {"nc_block", 10, 3100, 20, false, false, false},
    {"eigen_kc_and_mc_blocks", 41, 1000, 1300, false, true, true},
    {"a_transposed", 27, 70, 65, true, false, false},
    {"b_transposed", 24, 75, 90, false, true, true},
    {"both_transposed", 19, 130, 33, true, true, false},
};

// A (M, K) or its transpose stored (K, M); B (K, N) or stored (N, K); leading dimensions
// 3 larger than the width so that strides are exercised.
struct Operands {
  std::vector<float> a, b, c0;
  MatrixView A, B;
  int64_t ldc;
};

Operands make_operands(const GemmCase& c) {
  Operands o;
  const int64_t lda = (c.a_transposed ? c.M : c.K) + 3, ldb = (c.b_transposed ? c.K : c.N) + 3;
  o.a = random_floats((c.a_transposed ? c.K : c.M) * lda, 1);
  o.b = random_floats((c.b_transposed ? c.N : c.K) * ldb, 2);
  o.ldc = c.N + 3;
  o.c0 = random_floats(c.M * o.ldc, 3);
  o.A = c.a_transposed ? MatrixView::transposed(o.a.data(), lda)
                       : MatrixView::row_major(o.a.data(), lda);
  o.B = c.b_transposed ? MatrixView::transposed(o.b.data(), ldb)
                       : MatrixView::row_major(o.b.data(), ldb);
  return o;
}

double at(const MatrixView& v, int64_t i, int64_t j) {
  return v.data[i * v.rs + j * v.cs];
}

// Relative error of C against the double product (plus C0 when accumulating); the padding
// columns of C must be untouched.
double error(const GemmCase& c, const Operands& o, const std::vector<float>& C) {
  double err = 0, scale = 0;
  for (int64_t i = 0; i < c.M; ++i) {
    for (int64_t j = 0; j < c.N; ++j) {
      double s = c.accumulate ? o.c0[i * o.ldc + j] : 0.0;
      for (int64_t k = 0; k < c.K; ++k) s += at(o.A, i, k) * at(o.B, k, j);
      err = std::max(err, std::abs(C[i * o.ldc + j] - s));
      scale = std::max(scale, std::abs(s));
    }
    for (int64_t j = c.N; j < o.ldc; ++j)
      if (C[i * o.ldc + j] != o.c0[i * o.ldc + j]) return 1e30;
  }
  return err / scale;
}

class GemmTable : public ::testing::TestWithParam<std::tuple<GemmCase, GemmKernel>> {};

TEST_P(GemmTable, MatchesDoubleProduct) {
  const auto [c, kernel] = GetParam();
  const Operands o = make_operands(c);
  std::vector<float> C = o.c0;
  nn::gemm(kernel, c.M, c.N, c.K, o.A, o.B, C.data(), o.ldc, c.accumulate);
  EXPECT_LT(error(c, o, C), 1e-5) << c.name << " " << nn::to_string(kernel);
}

TEST_P(GemmTable, PreparedAOnRowRanges) {
  const auto [c, kernel] = GetParam();
  const Operands o = make_operands(c);
  std::vector<float> storage(nn::PreparedA::packed_floats(c.M, c.K));
  for (const int64_t uses : {1, 2}) {  // 1: A stays a view, each product packs it
    nn::PreparedA prepared;
    prepared.prepare(kernel, c.M, c.K, o.A, storage.data(), c.N, uses);
    // Rows in two ranges split at a multiple of 8, as the conv kernels split them.
    std::vector<float> C = o.c0;
    const int64_t split = std::min<int64_t>(c.M, 8);
    nn::gemm(prepared, 0, split, c.N, o.B, C.data(), o.ldc, c.accumulate);
    nn::gemm(prepared, split, c.M - split, c.N, o.B, C.data() + split * o.ldc, o.ldc, c.accumulate);
    EXPECT_LT(error(c, o, C), 1e-5) << c.name << " " << nn::to_string(kernel) << " uses " << uses;
  }
}

// B handed over block by block in the packed layout gemm.h documents.
class ViewSource final : public nn::BlockSource {
 public:
  explicit ViewSource(MatrixView B) : B_(B) {}
  void pack(int64_t k0, int64_t kc, int64_t j0, int64_t nc, float* out) const override {
    for (int64_t j = 0; j < nc;) {
      const int64_t w = nn::b_panel_width(nc - j);
      for (int64_t k = 0; k < kc; ++k)
        for (int64_t c = 0; c < w; ++c)
          out[j * kc + k * w + c] = static_cast<float>(at(B_, k0 + k, j0 + j + c));
      j += w;
    }
  }

 private:
  MatrixView B_;
};

TEST_P(GemmTable, BlockSourceOnRowRanges) {
  const auto [c, kernel] = GetParam();
  const Operands o = make_operands(c);
  std::vector<float> storage(nn::PreparedA::packed_floats(c.M, c.K));
  nn::PreparedA prepared;
  prepared.prepare(kernel, c.M, c.K, o.A, storage.data(), c.N, 2);
  std::vector<float> C = o.c0;
  const ViewSource source(o.B);
  if (!prepared.self_contained()) {  // only A packed for Eigen's kernel takes a source
    EXPECT_THROW(nn::gemm(prepared, 0, c.M, c.N, source, C.data(), o.ldc, c.accumulate),
                 std::invalid_argument);
    return;
  }
  const int64_t split = std::min<int64_t>(c.M, 8);
  nn::gemm(prepared, 0, split, c.N, source, C.data(), o.ldc, c.accumulate);
  nn::gemm(prepared, split, c.M - split, c.N, source, C.data() + split * o.ldc, o.ldc,
           c.accumulate);
  EXPECT_LT(error(c, o, C), 1e-5) << c.name << " " << nn::to_string(kernel);
}

// adopt_eigen + packed_offset must describe exactly the layout prepare() packs.
TEST(Gemm, AdoptedEigenPackingMatchesPrepare) {
  for (const GemmCase& c : kCases) {
    const Operands o = make_operands(c);
    const int64_t floats = nn::PreparedA::packed_floats(c.M, c.K);
    std::vector<float> packed(floats, -1.f), adopted(floats, -1.f);
    nn::PreparedA prepared, written;
    prepared.prepare(GemmKernel::Eigen, c.M, c.K, o.A, packed.data(), c.N, 2);
    written.adopt_eigen(c.M, c.K, adopted.data(), c.N);
    for (int64_t r = 0; r < c.M; ++r)
      for (int64_t k = 0; k < c.K; ++k)
        adopted[written.packed_offset(r, k)] = static_cast<float>(at(o.A, r, k));
    EXPECT_EQ(adopted, packed) << c.name;
    std::vector<float> C = o.c0;
    nn::gemm(written, 0, c.M, c.N, o.B, C.data(), o.ldc, c.accumulate);
    EXPECT_LT(error(c, o, C), 1e-5) << c.name;
  }
}

std::string case_name(const ::testing::TestParamInfo<std::tuple<GemmCase, GemmKernel>>& info) {
  return std::string(std::get<0>(info.param).name) + "_" + nn::to_string(std::get<1>(info.param));
}

INSTANTIATE_TEST_SUITE_P(Shapes, GemmTable,
                         ::testing::Combine(::testing::ValuesIn(kCases),
                                            ::testing::Values(GemmKernel::Eigen,
                                                              GemmKernel::EigenProduct)),
                         case_name);

TEST(Gemm, PreparedARejectsUnalignedRowStart) {
  const std::vector<float> a = random_floats(20 * 10, 4), b = random_floats(10 * 80, 5);
  std::vector<float> storage(nn::PreparedA::packed_floats(20, 10)), c(20 * 80);
  {
    const GemmKernel kernel = GemmKernel::Eigen;  // the kernel that packs A
    nn::PreparedA prepared;
    prepared.prepare(kernel, 20, 10, MatrixView::row_major(a.data(), 10), storage.data(), 80, 2);
    EXPECT_THROW(
        nn::gemm(prepared, 3, 5, 80, MatrixView::row_major(b.data(), 80), c.data(), 80, false),
        std::invalid_argument)
        << nn::to_string(kernel);
    EXPECT_THROW(
        nn::gemm(prepared, 16, 8, 80, MatrixView::row_major(b.data(), 80), c.data(), 80, false),
        std::invalid_argument)
        << nn::to_string(kernel);
  }
}

TEST(Gemm, SwitchNamesAndOverride) {
  const GemmKernel before = nn::default_gemm_kernel();
  EXPECT_EQ(nn::to_string(GemmKernel::Eigen), "eigen");
  EXPECT_EQ(nn::to_string(GemmKernel::EigenProduct), "eigen_product");
  nn::set_gemm_kernel(GemmKernel::Eigen);
  EXPECT_EQ(nn::default_gemm_kernel(), GemmKernel::Eigen);
  nn::set_gemm_kernel(GemmKernel::EigenProduct);
  EXPECT_EQ(nn::default_gemm_kernel(), GemmKernel::EigenProduct);
  nn::set_gemm_kernel(before);
  EXPECT_EQ(nn::default_gemm_kernel(), before);
}

}  // namespace
}  // namespace cullnet::test
