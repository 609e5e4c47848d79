// Winograd (nn/kernels/winograd.h): the tile blocks at several thread counts, the
// backward-weights accumulation over blocks, the weight transform, and the transform
// written straight into the GEMM's packed layout. Error bounds: conv_test_util.h.
#include "nn/kernels/winograd.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include "nn/kernels/gemm.h"
#include "nn/layers/conv2d.h"
#include "tests/nn/conv_test_util.h"

namespace cullnet::test {
namespace {

using nn::Conv2d;
using nn::ConvAlgorithm;
using nn::Tensor;

TEST(Winograd, SameResultAtEveryThreadCount) {
  // 1 thread: private blocks; 2-3 threads: private blocks split differently or the shared
  // block; each against the double reference (the blocking changes only the tile order).
  // Tile blocks that span tile rows and images (168 tiles, private blocks at 2 threads),
  // and a shared block over 4 small images (24 tiles).
  const ConvCase cases[] = {
      {"winograd_blocks_span_images", 3, 8, 30, 26, 16, 3, 1, 1, true},
      {"winograd_shared_block_batch", 4, 16, 7, 9, 24, 3, 1, 1, false},
  };
  for (const ConvCase& c : cases) {
    Conv2d conv(c.options());
    conv.set_algorithm(ConvAlgorithm::Winograd);
    fill(conv.weight.value, 51, 0.3f);
    if (c.bias) fill(conv.bias.value, 52);
    Tensor x(c.input_shape());
    fill(x, 53);
    Tensor dy(conv.output_shape(x.shape()));
    fill(dy, 54);
    const ReferencePasses ref = reference_passes(conv, x, dy);
    const int before = omp_get_max_threads();
    for (int threads : {1, 2, 3}) {
      omp_set_num_threads(threads);
      EXPECT_LT(relative_error(conv.forward(x).data(), ref.y), bound(ConvAlgorithm::Winograd))
          << c.name << " threads " << threads;
      EXPECT_LT(relative_error(conv.backward(dy).data(), ref.dx), bound(ConvAlgorithm::Winograd))
          << c.name << " threads " << threads;
    }
    omp_set_num_threads(before);
  }
}

TEST(Winograd, BackwardWeightsAccumulatesOverBlocksAndCallers) {
  // Blocks of 5 tiles: they split tile rows and span images (3 images of 3 x 3 tiles, the
  // last tiles clipped at 10 x 9), so Z accumulates over 6 blocks; the kernel adds to what
  // dW and db hold, as the layer's gradients do.
  const nn::ConvGeometry g = nn::ConvGeometry::make(3, 5, 10, 9, 7, 3, 1, 1);
  const std::vector<float> x = random_floats(g.N * g.Cin * g.H * g.W, 61);
  const std::vector<float> dy = random_floats(g.N * g.Cout * g.P(), 62);
  const std::vector<double> xd(x.begin(), x.end()), dyd(dy.begin(), dy.end());
  std::vector<double> ref_dw(g.Cout * g.Cin * 9, 0.0), ref_db(g.Cout, 0.0);
  nn::reference::conv2d_backward_weights<double>(g, xd.data(), dyd.data(), ref_dw.data());
  nn::reference::conv2d_backward_bias<double>(g, dyd.data(), ref_db.data());
  const int before = omp_get_max_threads();
  for (int threads : {1, 2, 3})
    for (int64_t block_tiles : {5, 0}) {
      omp_set_num_threads(threads);
      std::vector<float> dw(ref_dw.size(), 1.f), db(g.Cout, 2.f);
      nn::winograd_conv_backward_weights(g, x.data(), dy.data(), dw.data(), db.data(), block_tiles);
      for (float& v : dw) v -= 1.f;
      for (float& v : db) v -= 2.f;
      EXPECT_LT(relative_error(dw.data(), ref_dw), dw_bound(ConvAlgorithm::Winograd))
          << "threads " << threads << " block_tiles " << block_tiles;
      EXPECT_LT(relative_error(db.data(), ref_db), 1e-5)
          << "threads " << threads << " block_tiles " << block_tiles;
    }
  omp_set_num_threads(before);
}

TEST(Winograd, TransformOfDeltaKernelIsIdentityOnTiles) {
  // A kernel with 1 at the centre copies x: every output equals the input (pad 1).
  const nn::ConvGeometry g = nn::ConvGeometry::make(1, 1, 9, 11, 1, 3, 1, 1);
  const float w[9] = {0, 0, 0, 0, 1, 0, 0, 0, 0};
  std::vector<float> u(36);
  nn::winograd_transform_weights(w, 1, 1, false, u.data());
  const std::vector<float> x = random_floats(99, 21);
  std::vector<float> y(99);
  nn::winograd_conv_forward(g, x.data(), u.data(), {}, y.data());
  for (int i = 0; i < 99; ++i) EXPECT_NEAR(y[i], x[i], 1e-5) << i;
}

TEST(Winograd, TransformPackedEqualsPackingThePlainTransform) {
  // Straight into Eigen's layout, against the plain transform packed by
  // winograd_prepare_transforms: the same floats where the layout puts them, forward and
  // flipped, on channel counts with and without panel edges (and U(xi) of several K
  // blocks: 600 columns).
  const nn::GemmKernel before = nn::default_gemm_kernel();
  nn::set_gemm_kernel(nn::GemmKernel::Eigen);
  for (const auto& [Cout, Cin] : {std::pair<int64_t, int64_t>{8, 12}, {7, 5}, {13, 600}})
    for (const bool flip : {false, true}) {
      // The forward that reads U: (Cout, Cin) of the layer, or (Cin, Cout) flipped.
      const int64_t rows = flip ? Cin : Cout, cols = flip ? Cout : Cin;
      const nn::ConvGeometry g = nn::ConvGeometry::make(2, cols, 9, 9, rows, 3, 1, 1);
      const std::vector<float> w = random_floats(Cout * Cin * 9, 71);
      std::vector<float> u(nn::kWinogradPositions * rows * cols);
      nn::winograd_transform_weights(w.data(), Cout, Cin, flip, u.data());
      const int64_t floats = nn::winograd_prepared_floats(g);
      std::vector<float> packed(floats, 0.f), fused(floats, 0.f);
      nn::PreparedU from_plain, direct;
      nn::winograd_prepare_transforms(g, nn::GemmKernel::Eigen, u.data(), packed.data(),
                                      from_plain);
      ASSERT_TRUE(nn::winograd_transform_packed(g, w.data(), flip, fused.data(), direct));
      double err = 0;
      for (int64_t i = 0; i < floats; ++i)
        err = std::max<double>(err, std::abs(fused[i] - packed[i]));
      EXPECT_LT(err, 1e-6) << Cout << " x " << Cin << (flip ? " flipped" : "");
    }
  nn::set_gemm_kernel(nn::GemmKernel::EigenProduct);
  nn::PreparedU unused;
  float storage = 0;
  EXPECT_FALSE(nn::winograd_transform_packed(nn::ConvGeometry::make(1, 1, 4, 4, 1, 3, 1, 1),
                                             &storage, false, &storage, unused));
  nn::set_gemm_kernel(before);
}

}  // namespace
}  // namespace cullnet::test
