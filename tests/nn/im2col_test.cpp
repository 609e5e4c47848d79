// im2col (nn/kernels/im2col.h): the column matrix of pixel ranges that start and end
// inside output rows, against its definition
//   col((ci k + kh) k + kw, p - p0) = x(ci, oh s - pad + kh, ow s - pad + kw), p = oh Wo + ow
// (zero outside the image), for strides 1, 2 (the vector gather, its tails and its edge
// reads: x is allocated exactly, so the sanitizer build catches a read past it) and 3; and
// im2col_pack against the same matrix laid out in the GEMM's panels (gemm.h), exactly; and
// col2im_rows (the stride-2 vector scatter too) against the scatter of the definition, and
// col2im_transposed_rows against col2im_rows.
#include "nn/kernels/im2col.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <iterator>
#include <vector>

#include "nn/kernels/gemm.h"
#include "tests/nn/gradcheck.h"

namespace cullnet::test {
namespace {

using nn::ConvGeometry;

// Cin, H, W, k, stride, pad: odd and even widths, rows shorter and longer than a panel.
const ConvGeometry kGeometries[] = {
    ConvGeometry::make(1, 3, 9, 34, 4, 3, 2, 1),
    ConvGeometry::make(1, 2, 7, 33, 4, 3, 2, 1),
    ConvGeometry::make(1, 2, 5, 100, 4, 3, 2, 1),
    ConvGeometry::make(1, 2, 6, 101, 4, 3, 2, 0),
    ConvGeometry::make(1, 4, 13, 13, 4, 7, 2, 3),
    ConvGeometry::make(1, 2, 6, 70, 4, 3, 1, 1),
    ConvGeometry::make(1, 2, 10, 11, 4, 3, 3, 1),
    ConvGeometry::make(1, 3, 4, 60, 4, 1, 2, 0),
    // Rows of 32 = 2 vectors whose last input column is x's last float: a gather step that
    // read one float past its need would read past x.
    ConvGeometry::make(1, 2, 9, 64, 4, 3, 2, 1),
};

float at(const ConvGeometry& g, const std::vector<float>& x, int64_t k, int64_t p) {
  const int64_t ci = k / (g.k * g.k), kh = k / g.k % g.k, kw = k % g.k;
  const int64_t ih = p / g.Wo * g.stride - g.pad + kh, iw = p % g.Wo * g.stride - g.pad + kw;
  if (ih < 0 || ih >= g.H || iw < 0 || iw >= g.W) return 0.f;
  return x[(ci * g.H + ih) * g.W + iw];
}

TEST(Im2col, ColumnsOfPixelRangesMatchTheDefinition) {
  for (const ConvGeometry& g : kGeometries) {
    const std::vector<float> x = random_floats(g.Cin * g.H * g.W, 7);
    const int64_t P = g.P(), K = g.K();
    // Whole image, ranges inside one row, across rows, ending at the last pixel.
    const int64_t ranges[][2] = {{0, P}, {1, 2}, {3, g.Wo + 5}, {g.Wo - 1, P}, {P / 2, P / 2 + 40}};
    for (const auto& r : ranges) {
      const int64_t p0 = std::min(r[0], P - 1), p1 = std::min(r[1], P), n = p1 - p0;
      std::vector<float> col(K * n, -7.f);
      nn::im2col_columns(g, x.data(), p0, p1, 0, g.Cin, col.data());
      int64_t wrong = 0;
      for (int64_t k = 0; k < K; ++k)
        for (int64_t j = 0; j < n; ++j) wrong += col[k * n + j] != at(g, x, k, p0 + j);
      EXPECT_EQ(wrong, 0) << "W " << g.W << " k " << g.k << " stride " << g.stride << " pixels ["
                          << p0 << ", " << p1 << ")";
    }
  }
}

TEST(Im2col, PackWritesTheGemmPanels) {
  for (const ConvGeometry& g : kGeometries) {
    const std::vector<float> x = random_floats(g.Cin * g.H * g.W, 8);
    const int64_t P = g.P(), K = g.K();
    // Blocks of rows [k0, k0 + kc) and columns [p0, p0 + n): panel tails 32, 16, 8, 4, 1.
    const int64_t blocks[][4] = {
        {0, K, 0, P}, {1, K - 1, 5, 61}, {2, 3, 0, 29}, {K - 1, 1, 7, 111}};
    for (const auto& b : blocks) {
      const int64_t k0 = std::min(b[0], K - 1), kc = std::min(b[1], K - k0),
                    p0 = std::min(b[2], P - 1), n = std::min(b[3], P - p0);
      std::vector<float> out(kc * n, -7.f);
      nn::im2col_pack(g, x.data(), k0, kc, p0, n, out.data());
      int64_t wrong = 0;
      for (int64_t j = 0; j < n;) {  // panel (j, w): column j + c of row k at j kc + k w + c
        const int64_t w = nn::b_panel_width(n - j);
        for (int64_t k = 0; k < kc; ++k)
          for (int64_t c = 0; c < w; ++c)
            wrong += out[j * kc + k * w + c] != at(g, x, k0 + k, p0 + j + c);
        j += w;
      }
      EXPECT_EQ(wrong, 0) << "W " << g.W << " k " << g.k << " stride " << g.stride << " block "
                          << k0 << "+" << kc << " x " << p0 << "+" << n;
    }
  }
}

TEST(Im2col, Col2imAddsEachColumnEntryAtItsInputPixel) {
  for (const ConvGeometry& g : kGeometries) {
    const int64_t P = g.P(), K = g.K(), HW = g.H * g.W;
    const std::vector<float> col = random_floats(K * P, 9);
    std::vector<float> dx = random_floats(g.Cin * HW, 10);  // col2im adds to it
    std::vector<double> want(dx.begin(), dx.end());
    for (int64_t k = 0; k < K; ++k)
      for (int64_t p = 0; p < P; ++p) {
        const int64_t ci = k / (g.k * g.k), kh = k / g.k % g.k, kw = k % g.k;
        const int64_t ih = p / g.Wo * g.stride - g.pad + kh, iw = p % g.Wo * g.stride - g.pad + kw;
        if (ih >= 0 && ih < g.H && iw >= 0 && iw < g.W)
          want[(ci * g.H + ih) * g.W + iw] += col[k * P + p];
      }
    nn::col2im_rows(g, col.data(), 0, g.Ho, 0, g.Cin, dx.data());
    double err = 0;
    for (int64_t i = 0; i < g.Cin * HW; ++i) err = std::max(err, std::abs(dx[i] - want[i]));
    EXPECT_LT(err, 1e-5) << "W " << g.W << " k " << g.k << " stride " << g.stride;
  }
}

TEST(Im2col, Col2imTransposedAddsWhatCol2imAdds) {
  // A band of output rows [1, Ho - 1) (edges on both sides), in two channel ranges as two
  // threads would split them, from dcol^T with a row stride wider than K, against
  // col2im_rows of the same band untransposed.
  for (const ConvGeometry& g : kGeometries) {
    const int64_t K = g.K(), HW = g.H * g.W, oh0 = 1, oh1 = std::max<int64_t>(2, g.Ho - 1);
    const int64_t width = (oh1 - oh0) * g.Wo, ldT = K + 3;
    const std::vector<float> colT = random_floats(width * ldT, 11);
    std::vector<float> col(K * width);
    for (int64_t k = 0; k < K; ++k)
      for (int64_t p = 0; p < width; ++p) col[k * width + p] = colT[p * ldT + k];
    std::vector<float> want = random_floats(g.Cin * HW, 12), dx = want;
    nn::col2im_rows(g, col.data(), oh0, oh1, 0, g.Cin, want.data());
    const int64_t half = g.Cin / 2;
    nn::col2im_transposed_rows(g, colT.data(), ldT, oh0, oh1, 0, half, dx.data());
    nn::col2im_transposed_rows(g, colT.data(), ldT, oh0, oh1, half, g.Cin, dx.data());
    double err = 0;
    for (int64_t i = 0; i < g.Cin * HW; ++i) err = std::max<double>(err, std::abs(dx[i] - want[i]));
    EXPECT_LT(err, 1e-5) << "W " << g.W << " k " << g.k << " stride " << g.stride;
  }
}

TEST(Im2col, PanelWidthsAreEigensLhsPanels) {
  // AVX-512 floats: 3, 2, 1 packets of 16, then 8, 4, 1 (gemm.h).
  if (nn::b_panel_width(1000) != 48) GTEST_SKIP() << "not an AVX-512 build";
  const int64_t remaining[] = {48, 47, 32, 31, 16, 15, 8, 7, 4, 3, 1};
  const int64_t width[] = {48, 32, 32, 16, 16, 8, 8, 4, 4, 1, 1};
  for (size_t i = 0; i < std::size(remaining); ++i)
    EXPECT_EQ(nn::b_panel_width(remaining[i]), width[i]) << remaining[i];
}

}  // namespace
}  // namespace cullnet::test
