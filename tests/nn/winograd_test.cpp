// The fast convolution paths on the two networks' layer shapes (channels and images
// scaled down to keep the suite fast), each algorithm with each GEMM kernel (gemm.h)
// against the double reference, forward and both gradients; Winograd's tile blocks at
// several thread counts; plus the Winograd weight-transform cache rules.
//
// Error bounds, as max |fast - ref| / max |ref| over the whole output/gradient:
//   Reference, Im2col   1e-5  (float accumulation over K <= 4608)
//   Winograd F(4x4,3x3) 5e-4  (the transforms' constants lose about two digits)
//   Winograd F(3x3,4x4) 1e-4  (backward-weights: the sum over tiles averages the rounding)
#include "nn/kernels/winograd.h"

#include <gtest/gtest.h>
#include <omp.h>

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

double bound(ConvAlgorithm a) {
  return a == ConvAlgorithm::Winograd ? 5e-4 : 1e-5;
}
// Backward-weights sums products over every tile, which averages the transforms' rounding:
// F(3x3, 4x4) measured <= 1.1e-5 on full-size layers (Darknet 208/52/13, ResNet 28/7).
double dw_bound(ConvAlgorithm a) {
  return a == ConvAlgorithm::Winograd ? 1e-4 : 1e-5;
}

// Darknet-53 + YOLOv3 head (416 -> 13) and ResNet-50 (4-channel stem, 112 -> 4): the
// distinct kinds of layer, channels / 8 and images / 8 (K and tile counts stay
// representative; odd image sizes as in the networks: 13, 7).
const ConvCase kNetworkCases[] = {
    {"darknet_stem_3x3_3to32", 1, 3, 52, 52, 4, 3, 1, 1, false},
    {"darknet_down_3x3_s2", 1, 4, 52, 52, 8, 3, 2, 1, false},
    {"darknet_res_1x1", 1, 16, 26, 26, 8, 1, 1, 0, false},
    {"darknet_res_3x3", 1, 8, 26, 26, 16, 3, 1, 1, false},
    {"darknet_3x3_at_13", 1, 64, 13, 13, 128, 3, 1, 1, false},
    // Full width (dW of 1.2M floats: backward-weights' shared-band path), tiny image.
    {"darknet_3x3_full_width_dW", 1, 512, 3, 3, 256, 3, 1, 1, false},
    {"yolo_head_1x1_bias", 1, 128, 13, 13, 27, 1, 1, 0, true},
    {"resnet_stem_7x7_s2", 2, 4, 28, 28, 8, 7, 2, 3, false},
    {"resnet_1x1_s2_downsample", 2, 32, 14, 14, 64, 1, 2, 0, false},
    {"resnet_3x3_at_7", 2, 32, 7, 7, 32, 3, 1, 1, false},
    {"resnet_bottleneck_3x3_batch", 3, 16, 14, 14, 16, 3, 1, 1, true},
    // Winograd tile blocks that span tile rows and images (168 tiles, private blocks at 2
    // threads), and a shared block over 4 small images (24 tiles).
    {"winograd_blocks_span_images", 3, 8, 30, 26, 16, 3, 1, 1, true},
    {"winograd_shared_block_batch", 4, 16, 7, 9, 24, 3, 1, 1, false},
    // Channels that are not multiples of Eigen's 4-row panels: the per-call transform's
    // edge groups (winograd_transform_packed), forward and flipped.
    {"winograd_odd_channels", 2, 5, 9, 9, 7, 3, 1, 1, true},
    // im2col on small images: all images in one GEMM split over output channels
    // (N P <= 2 Cout), Cout not a multiple of 8; 3x3 and pointwise.
    {"im2col_batched_images_3x3", 2, 24, 5, 5, 60, 3, 1, 1, true},
    {"im2col_batched_images_1x1", 3, 20, 4, 5, 44, 1, 1, 0, true},
    // Backward-weights with a private dW per thread (>= 2 bands per thread: 4 images of
    // one band each), and a pointwise layer of one band (shared path: dW's rows split).
    {"im2col_private_dw_per_thread", 4, 3, 24, 20, 8, 3, 1, 1, true},
    {"im2col_one_band_pointwise_dw", 1, 96, 13, 13, 40, 1, 1, 0, true},
};

// Runs fn with the process-wide GEMM kernel set to k, restoring the previous one after.
template <class Fn>
void with_gemm(nn::GemmKernel k, Fn&& fn) {
  const nn::GemmKernel before = nn::default_gemm_kernel();
  nn::set_gemm_kernel(k);
  fn();
  nn::set_gemm_kernel(before);
}

class ConvNetworkShapes
    : public ::testing::TestWithParam<std::tuple<ConvCase, ConvAlgorithm, nn::GemmKernel>> {};

TEST_P(ConvNetworkShapes, ForwardAndGradientsMatchDoubleReference) {
  const auto [c, algorithm, kernel] = GetParam();
  with_gemm(kernel, [&, c = c, algorithm = algorithm] {
    Conv2d conv(c.options());
    conv.set_algorithm(algorithm);
    fill(conv.weight.value, 11, 0.3f);
    if (c.bias) fill(conv.bias.value, 12);
    Tensor x(c.input_shape());
    fill(x, 13);
    Tensor dy(conv.output_shape(x.shape()));
    fill(dy, 14);
    const Tensor& y = conv.forward(x);
    const Tensor& dx = conv.backward(dy);
    const ReferencePasses ref = reference_passes(conv, x, dy);
    // The layer accumulated into zeroed grads, so they hold this call's gradients.
    const double tol = bound(algorithm);
    EXPECT_LT(relative_error(y.data(), ref.y), tol) << c.name << " forward";
    EXPECT_LT(relative_error(dx.data(), ref.dx), tol) << c.name << " dL/dx";
    EXPECT_LT(relative_error(conv.weight.grad.data(), ref.dw),
              dw_bound(conv.backward_weights_algorithm(x.shape())))
        << c.name << " dL/dW";
    if (c.bias) {
      EXPECT_LT(relative_error(conv.bias.grad.data(), ref.db), 1e-5) << c.name << " dL/db";
    }
    // Inference: the first forward packs the GEMM operand (Eigen: kept, conv2d.h), the
    // second runs on the kept one.
    conv.set_training(false);
    for (int call = 0; call < 2; ++call)
      EXPECT_LT(relative_error(conv.forward(x).data(), ref.y), tol)
          << c.name << " inference forward, call " << call;
  });
}

std::string case_name(
    const ::testing::TestParamInfo<std::tuple<ConvCase, ConvAlgorithm, nn::GemmKernel>>& info) {
  return std::string(std::get<0>(info.param).name) + "_" + nn::to_string(std::get<1>(info.param)) +
         "_" + nn::to_string(std::get<2>(info.param));
}

INSTANTIATE_TEST_SUITE_P(
    Networks, ConvNetworkShapes,
    ::testing::Combine(::testing::ValuesIn(kNetworkCases),
                       ::testing::Values(ConvAlgorithm::Im2col, ConvAlgorithm::Winograd,
                                         ConvAlgorithm::Auto),
                       ::testing::Values(nn::GemmKernel::Eigen, nn::GemmKernel::EigenProduct,
                                         nn::GemmKernel::Packed)),
    case_name);

TEST(Winograd, SameResultAtEveryThreadCount) {
  // 1 thread: private blocks; 2-3 threads: private blocks split differently or the shared
  // block; each against the double reference (the blocking changes only the tile order).
  for (const ConvCase& c : {kNetworkCases[11], kNetworkCases[12]}) {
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

// Which output of an im2col layer (training mode) a thread-count test checks.
enum class Checked { Y, Dx, Dw };

// Runs each case's layer with the im2col kernels at 1, 2 and 3 threads and checks one
// output against the double reference (dW: accumulated from zero in each run).
template <size_t N>
void expect_im2col_at_every_thread_count(const ConvCase (&cases)[N], Checked checked) {
  const int before = omp_get_max_threads();
  for (const ConvCase& c : cases) {
    Conv2d conv(c.options());
    conv.set_algorithm(ConvAlgorithm::Im2col);
    conv.set_training(true);
    fill(conv.weight.value, 81, 0.3f);
    if (c.bias) fill(conv.bias.value, 84);
    Tensor x(c.input_shape());
    fill(x, 82);
    Tensor dy(conv.output_shape(x.shape()));
    fill(dy, 83);
    const ReferencePasses ref = reference_passes(conv, x, dy);
    for (int threads : {1, 2, 3}) {
      omp_set_num_threads(threads);
      conv.weight.grad.zero();
      if (c.bias) conv.bias.grad.zero();
      const Tensor& y = conv.forward(x);
      double error = 0;
      if (checked == Checked::Y) {
        error = relative_error(y.data(), ref.y);
      } else {
        const Tensor& dx = conv.backward(dy);
        error = checked == Checked::Dx ? relative_error(dx.data(), ref.dx)
                                       : relative_error(conv.weight.grad.data(), ref.dw);
      }
      EXPECT_LT(error, checked == Checked::Dw ? dw_bound(ConvAlgorithm::Im2col)
                                              : bound(ConvAlgorithm::Im2col))
          << c.name << " threads " << threads;
    }
  }
  omp_set_num_threads(before);
}

TEST(Im2col, BackwardDataSameAtEveryThreadCount) {
  // One image and more threads than images: the shared-band path, whose GEMM runs
  // transposed for bands narrower than 256 columns (13x13: 169; the stride-2 layer into
  // 13x13 likewise) and as it stands for wider ones (26x26: 676). At 1 thread each image is
  // its own task. Small images, batched into one GEMM at any thread count: transposed below
  // 256 columns (3 images of 5x5: 75), as it stands above (6 of 7x7: 294), pointwise too.
  const ConvCase cases[] = {
      {"at_13_transposed", 1, 24, 13, 13, 40, 3, 1, 1, false},
      {"stride_2_into_13_transposed", 1, 16, 26, 26, 24, 3, 2, 1, false},
      {"at_26_as_is", 1, 8, 26, 26, 16, 3, 1, 1, false},
      {"batch_at_5_transposed", 3, 12, 5, 5, 20, 3, 1, 1, false},
      {"batch_pointwise_at_5_transposed", 3, 12, 5, 5, 20, 1, 1, 0, false},
      {"batch_at_7_as_is", 6, 12, 7, 7, 20, 3, 1, 1, false},
      {"batch_pointwise_at_7_as_is", 6, 12, 7, 7, 20, 1, 1, 0, false},
  };
  expect_im2col_at_every_thread_count(cases, Checked::Dx);
}

TEST(Im2col, TrainingForwardSameAtEveryThreadCount) {
  // Training (W packed per call) with the output channels split over the threads (the
  // batch's output columns <= 2 Cout): the GEMM runs transposed, y^T = col^T W^T, when
  // there are fewer than 256 columns (one 13x13 image: 169; three 5x5 images side by side:
  // 75), and as it stands for more (26x26: 676) and for pointwise layers. Output channels
  // that are not a multiple of the threads' 8-row split, and a bias (the epilogue after
  // the transpose).
  const ConvCase cases[] = {
      {"at_13_transposed", 1, 8, 13, 13, 100, 3, 1, 1, true},
      {"batch_at_5_transposed", 3, 8, 5, 5, 41, 3, 1, 1, true},
      {"at_26_as_is", 1, 4, 26, 26, 340, 3, 1, 1, true},
      {"pointwise_at_13_as_is", 1, 24, 13, 13, 100, 1, 1, 0, true},
  };
  expect_im2col_at_every_thread_count(cases, Checked::Y);
}

TEST(Im2col, BackwardWeightsSameAtEveryThreadCount) {
  // Small dW, one image: the private path (each thread sums its bands into its own dW copy)
  // needs 2 bands per thread; an image that fits one band is cut into that many if they
  // keep >= 512 columns (50x50: 4 bands of 13, 13, 13, 11 rows at 2 threads), else the
  // shared path splits dW's rows (26x26; 3 threads at 50x50). K < 48 (3 input channels:
  // 27) runs the private GEMMs transposed, dW^T += col dy^T.
  const ConvCase cases[] = {
      {"pointwise_at_50_rebanded", 1, 64, 50, 50, 12, 1, 1, 0, true},
      {"at_50_rebanded", 1, 8, 50, 50, 12, 3, 1, 1, false},
      {"k_27_rebanded_transposed", 1, 3, 50, 50, 12, 3, 1, 1, false},
      {"at_26_shared", 1, 4, 26, 26, 12, 3, 1, 1, false},
  };
  expect_im2col_at_every_thread_count(cases, Checked::Dw);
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
  nn::set_gemm_kernel(nn::GemmKernel::Packed);
  nn::PreparedU unused;
  float storage = 0;
  EXPECT_FALSE(nn::winograd_transform_packed(nn::ConvGeometry::make(1, 1, 4, 4, 1, 3, 1, 1),
                                             &storage, false, &storage, unused));
  nn::set_gemm_kernel(before);
}

// The rule of conv2d.h for what inference keeps (Winograd's transform; with Eigen, the
// packed operand of either algorithm), on every GEMM kernel.
TEST(Conv2d, InferenceKeepsWeightOperandsUntilInvalidated) {
  for (const ConvAlgorithm a : {ConvAlgorithm::Im2col, ConvAlgorithm::Winograd})
    for (const nn::GemmKernel k :
         {nn::GemmKernel::Eigen, nn::GemmKernel::EigenProduct, nn::GemmKernel::Packed})
      with_gemm(k, [&] {
        const std::string what = nn::to_string(a) + " " + nn::to_string(k);
        Conv2d conv({8, 8, 3, 1, 1, true});
        conv.set_algorithm(a);
        fill(conv.weight.value, 31);
        conv.set_training(false);
        Tensor x({1, 8, 12, 12});
        fill(x, 32);
        const std::vector<float> y1 = values(conv.forward(x));
        const std::vector<float> again = values(conv.forward(x));
        for (size_t i = 0; i < y1.size(); ++i) ASSERT_EQ(again[i], y1[i]) << what;
        // Writing the weights in inference mode without invalidating is caught wherever
        // something derived from them is kept.
        for (int64_t i = 0; i < conv.weight.value.numel(); ++i) conv.weight.value[i] *= 2;
        if (a == ConvAlgorithm::Winograd || k == nn::GemmKernel::Eigen) {
          EXPECT_THROW(conv.forward(x), std::logic_error) << what;
        }
        conv.invalidate_weights();
        const Tensor& y2 = conv.forward(x);
        for (size_t i = 0; i < y1.size(); ++i) EXPECT_NEAR(y2[i], 2 * y1[i], 1e-4) << what;
        // Training mode recomputes every call: changing weights just works.
        conv.set_training(true);
        for (int64_t i = 0; i < conv.weight.value.numel(); ++i) conv.weight.value[i] *= 0.5f;
        const Tensor& y3 = conv.forward(x);
        for (size_t i = 0; i < y1.size(); ++i) EXPECT_NEAR(y3[i], y1[i], 1e-4) << what;
        // Back in inference after training changed the weights: rebuilt, not stale.
        for (int64_t i = 0; i < conv.weight.value.numel(); ++i) conv.weight.value[i] *= 3;
        conv.set_training(false);
        const Tensor& y4 = conv.forward(x);
        for (size_t i = 0; i < y1.size(); ++i) EXPECT_NEAR(y4[i], 3 * y1[i], 1e-4) << what;
      });
}

TEST(Conv2d, FusedLeakyReluMatchesSeparateActivation) {
  for (ConvAlgorithm a :
       {ConvAlgorithm::Reference, ConvAlgorithm::Im2col, ConvAlgorithm::Winograd}) {
    Conv2d conv({6, 5, 3, 1, 1, true});
    conv.set_algorithm(a);
    fill(conv.weight.value, 41);
    fill(conv.bias.value, 42);
    Tensor x({2, 6, 9, 7});
    fill(x, 43);
    const std::vector<float> plain = values(conv.forward(x));
    conv.set_fused_leaky_relu(0.1f);
    const Tensor& fused = conv.forward(x);
    for (size_t i = 0; i < plain.size(); ++i)
      EXPECT_NEAR(fused[i], plain[i] > 0 ? plain[i] : 0.1f * plain[i], 1e-5) << nn::to_string(a);
    Tensor dy(fused.shape());
    EXPECT_THROW(conv.backward(dy), std::logic_error);
  }
}

}  // namespace
}  // namespace cullnet::test
