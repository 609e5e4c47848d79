// Conv2d: the reference against hand-computed values, gradient checks of every pass of
// every algorithm against central differences of the double reference, the fast paths
// against the reference on larger shapes, and the layer's error handling.
#include "nn/layers/conv2d.h"

#include <gtest/gtest.h>

#include <functional>

#include "nn/kernels/conv_algorithm.h"
#include "nn/reference/conv2d_ref.h"
#include "tests/nn/conv_test_util.h"
#include "tests/nn/gradcheck.h"

namespace cullnet::test {
namespace {

using nn::Conv2d;
using nn::ConvAlgorithm;
using nn::Tensor;

TEST(Conv2dReference, MatchesHandComputedValues) {
  // x = 1..9 on a 3x3 grid, all-ones 2x2 kernel, bias 1: each output is 1 + a 2x2 sum.
  const nn::ConvGeometry g = nn::ConvGeometry::make(1, 1, 3, 3, 1, 2, 1, 0);
  const float x[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9}, w[4] = {1, 1, 1, 1}, b[1] = {1};
  float y[4];
  nn::reference::conv2d_forward<float>(g, x, w, b, y);
  EXPECT_EQ(y[0], 13);
  EXPECT_EQ(y[1], 17);
  EXPECT_EQ(y[2], 25);
  EXPECT_EQ(y[3], 29);
  // Stride 2, padding 1, kernel w = (1, 2; 3, 4): y(0,0) sees only x(0,0) under w(1,1).
  const nn::ConvGeometry g2 = nn::ConvGeometry::make(1, 1, 3, 3, 1, 2, 2, 1);
  const float w2[4] = {1, 2, 3, 4};
  float y2[4];
  nn::reference::conv2d_forward<float>(g2, x, w2, nullptr, y2);
  ASSERT_EQ(g2.Ho, 2);
  EXPECT_EQ(y2[0], 4 * 1);
  EXPECT_EQ(y2[1], 3 * 2 + 4 * 3);
  EXPECT_EQ(y2[2], 2 * 4 + 4 * 7);
  EXPECT_EQ(y2[3], 1 * 5 + 2 * 6 + 3 * 8 + 4 * 9);
}

// Small shapes for finite differences: odd sizes, stride 2, 1x1, ResNet's stem
// (k 7, s 2, p 3), batch > 1, 4 input channels, bias on and off.
const ConvCase kGradCases[] = {
    {"odd_3x3_s1_p1", 2, 3, 5, 7, 4, 3, 1, 1, true},
    {"3x3_s2_p1", 1, 4, 7, 6, 3, 3, 2, 1, true},
    {"3x3_s1_p0_nobias", 2, 2, 6, 5, 3, 3, 1, 0, false},
    {"1x1_pointwise", 2, 5, 4, 3, 6, 1, 1, 0, true},
    {"1x1_s2_downsample", 2, 4, 5, 5, 3, 1, 2, 0, false},
    {"stem_7x7_s2_p3", 1, 4, 9, 8, 2, 7, 2, 3, true},
    {"3x3_s1_p2", 1, 3, 4, 4, 2, 3, 1, 2, true},
    {"winograd_tiles_ragged", 1, 3, 9, 6, 5, 3, 1, 1, true},
};

// Gradient-check tolerance: the conv is linear in each argument, so the double central
// difference is exact to ~1e-12 and the error is the float backward's rounding.
constexpr double kGradTolerance = 2e-5;

class Conv2dGradient : public ::testing::TestWithParam<std::tuple<ConvCase, ConvAlgorithm>> {};

TEST_P(Conv2dGradient, AllPassesMatchFiniteDifferencesOfDoubleReference) {
  const auto [c, algorithm] = GetParam();
  const nn::ConvGeometry g = c.geometry();
  Conv2d conv(c.options());
  conv.set_algorithm(algorithm);
  fill(conv.weight.value, 1);
  if (c.bias) fill(conv.bias.value, 2);
  Tensor x(c.input_shape());
  fill(x, 3);
  const Tensor& y = conv.forward(x);
  const std::vector<float> r = random_floats(y.numel(), 4);
  Tensor dy(y.shape());
  for (int64_t i = 0; i < dy.numel(); ++i) dy[i] = r[i];
  const Tensor& dx = conv.backward(dy);

  const std::vector<double> x0 = to_double(x.data(), x.numel());
  const std::vector<double> w0 = to_double(conv.weight.value.data(), conv.weight.value.numel());
  const std::vector<double> b0 =
      c.bias ? to_double(conv.bias.value.data(), g.Cout) : std::vector<double>(g.Cout, 0.0);
  std::vector<double> yd(g.N * g.Cout * g.P());
  const auto loss = [&](const std::vector<double>& xs, const std::vector<double>& ws,
                        const std::vector<double>& bs) {
    nn::reference::conv2d_forward<double>(g, xs.data(), ws.data(), bs.data(), yd.data());
    return weighted_sum(yd, r);
  };

  // Forward against the double reference.
  loss(x0, w0, b0);
  EXPECT_LT(relative_error(y.data(), yd), 1e-5) << c.name;

  const GradCheckResult gx =
      check_gradient([&](const std::vector<double>& t) { return loss(t, w0, b0); }, x0, values(dx));
  EXPECT_LT(gx.relative(), kGradTolerance) << c.name << " dL/dx, max error " << gx.max_abs_error;
  const GradCheckResult gw = check_gradient(
      [&](const std::vector<double>& t) { return loss(x0, t, b0); }, w0, values(conv.weight.grad));
  EXPECT_LT(gw.relative(), kGradTolerance) << c.name << " dL/dW, max error " << gw.max_abs_error;
  if (c.bias) {
    const GradCheckResult gb = check_gradient(
        [&](const std::vector<double>& t) { return loss(x0, w0, t); }, b0, values(conv.bias.grad));
    EXPECT_LT(gb.relative(), kGradTolerance) << c.name << " dL/db, max error " << gb.max_abs_error;
  }
}

std::string case_name(const ::testing::TestParamInfo<std::tuple<ConvCase, ConvAlgorithm>>& info) {
  return std::string(std::get<0>(info.param).name) + "_" + nn::to_string(std::get<1>(info.param));
}

INSTANTIATE_TEST_SUITE_P(Table, Conv2dGradient,
                         ::testing::Combine(::testing::ValuesIn(kGradCases),
                                            ::testing::Values(ConvAlgorithm::Reference,
                                                              ConvAlgorithm::Im2col,
                                                              ConvAlgorithm::Winograd)),
                         case_name);

TEST(Conv2d, BackwardAccumulatesParameterGradients) {
  const ConvCase c{"acc", 2, 3, 6, 5, 4, 3, 1, 1, true};
  Conv2d conv(c.options());
  fill(conv.weight.value, 5);
  fill(conv.bias.value, 6);
  Tensor x(c.input_shape());
  fill(x, 7);
  Tensor dy(conv.output_shape(x.shape()));
  fill(dy, 8);
  conv.forward(x);
  conv.backward(dy);
  const std::vector<float> once = values(conv.weight.grad), once_b = values(conv.bias.grad);
  conv.forward(x);
  conv.backward(dy);
  for (size_t i = 0; i < once.size(); ++i) EXPECT_NEAR(conv.weight.grad[i], 2 * once[i], 1e-4);
  for (size_t i = 0; i < once_b.size(); ++i) EXPECT_NEAR(conv.bias.grad[i], 2 * once_b[i], 1e-4);
}

TEST(Conv2d, WithoutInputGradientOnlyParametersLearn) {
  // set_input_gradient(false): the same dW and db on every path, and an empty dL/dx.
  const ConvCase c{"no_dx", 2, 4, 9, 8, 16, 3, 1, 1, true};
  for (ConvAlgorithm a :
       {ConvAlgorithm::Reference, ConvAlgorithm::Im2col, ConvAlgorithm::Winograd}) {
    std::vector<float> grads[2];
    for (bool input_gradient : {true, false}) {
      Conv2d conv(c.options());
      conv.set_algorithm(a);
      conv.set_input_gradient(input_gradient);
      fill(conv.weight.value, 15);
      fill(conv.bias.value, 16);
      Tensor x(c.input_shape());
      fill(x, 17);
      Tensor dy(conv.output_shape(x.shape()));
      fill(dy, 18);
      conv.forward(x);
      const Tensor& dx = conv.backward(dy);
      EXPECT_EQ(dx.numel(), input_gradient ? x.numel() : 0) << nn::to_string(a);
      grads[input_gradient] = values(conv.weight.grad);
      grads[input_gradient].insert(grads[input_gradient].end(), conv.bias.grad.data(),
                                   conv.bias.grad.data() + c.Cout);
    }
    EXPECT_EQ(grads[0], grads[1]) << nn::to_string(a);
  }
}

TEST(Conv2d, ReusesOutputBuffersAcrossCalls) {
  Conv2d conv({3, 8, 3, 1, 1, true});
  Tensor x({2, 3, 10, 10});
  fill(x, 9);
  const float* y0 = conv.forward(x).data();
  Tensor dy(conv.output_shape(x.shape()));
  const float* dx0 = conv.backward(dy).data();
  EXPECT_EQ(conv.forward(x).data(), y0);
  EXPECT_EQ(conv.backward(dy).data(), dx0);
}

TEST(Conv2d, ShapesAndErrorsNameTheProblem) {
  Conv2d conv({3, 8, 3, 2, 1, false});
  EXPECT_EQ(conv.output_shape({2, 3, 9, 8}), nn::Shape({2, 8, 5, 4}));
  EXPECT_DOUBLE_EQ(conv.flops({2, 3, 9, 8}), 2.0 * 2 * 8 * 5 * 4 * 3 * 9);
  Tensor wrong({1, 4, 9, 9});
  try {
    conv.forward(wrong);
    FAIL() << "expected ShapeError";
  } catch (const nn::ShapeError& e) {
    EXPECT_NE(std::string(e.what()).find("(1, 4, 9, 9)"), std::string::npos) << e.what();
  }
  Conv2d fresh({3, 8, 3, 1, 1, true});
  Tensor dy({1, 8, 4, 4});
  EXPECT_THROW(fresh.backward(dy), std::logic_error);
  Tensor x({1, 3, 4, 4});
  fresh.forward(x);
  Tensor bad_dy({1, 8, 4, 5});
  EXPECT_THROW(fresh.backward(bad_dy), nn::ShapeError);
  EXPECT_THROW(Conv2d({0, 8, 3, 1, 1, true}), std::invalid_argument);
  Conv2d big_kernel({3, 8, 5, 1, 1, false});
  EXPECT_THROW(big_kernel.forward(Tensor({1, 3, 2, 2})), nn::ShapeError);  // 2 + 2 < 5
}

TEST(Conv2d, CollectsWeightAndBiasByName) {
  Conv2d with({2, 3, 3, 1, 1, true}), without({2, 3, 1, 1, 0, false});
  std::vector<nn::NamedTensor> out;
  with.collect("conv1.", out);
  without.collect("conv2.", out);
  ASSERT_EQ(out.size(), 3u);
  EXPECT_EQ(out[0].name, "conv1.weight");
  EXPECT_EQ(out[1].name, "conv1.bias");
  EXPECT_EQ(out[2].name, "conv2.weight");
  EXPECT_TRUE(out[0].param->decay);
  EXPECT_FALSE(out[1].param->decay);
}

TEST(ConvAlgorithm, ParsesNamesAndDefaults) {
  EXPECT_EQ(nn::parse_conv_algorithm("winograd"), ConvAlgorithm::Winograd);
  EXPECT_EQ(nn::parse_conv_algorithm("im2col"), ConvAlgorithm::Im2col);
  EXPECT_THROW(nn::parse_conv_algorithm("fast"), std::invalid_argument);
  nn::set_default_conv_algorithm(ConvAlgorithm::Reference);
  Conv2d conv({4, 4, 3, 1, 1, true});
  EXPECT_EQ(conv.forward_algorithm({1, 4, 8, 8}), ConvAlgorithm::Reference);
  conv.set_algorithm(ConvAlgorithm::Im2col);
  EXPECT_EQ(conv.forward_algorithm({1, 4, 8, 8}), ConvAlgorithm::Im2col);
  nn::set_default_conv_algorithm(ConvAlgorithm::Default);
  // Winograd covers only 3x3 stride-1 layers (all three passes); other layers fall back.
  Conv2d pointwise({4, 4, 1, 1, 0, true}), strided({4, 4, 3, 2, 1, true});
  pointwise.set_algorithm(ConvAlgorithm::Winograd);
  strided.set_algorithm(ConvAlgorithm::Winograd);
  conv.set_algorithm(ConvAlgorithm::Winograd);
  EXPECT_EQ(pointwise.forward_algorithm({1, 4, 8, 8}), ConvAlgorithm::Im2col);
  EXPECT_EQ(strided.forward_algorithm({1, 4, 8, 8}), ConvAlgorithm::Im2col);
  EXPECT_EQ(conv.forward_algorithm({1, 4, 8, 8}), ConvAlgorithm::Winograd);
  EXPECT_EQ(conv.backward_data_algorithm({1, 4, 8, 8}), ConvAlgorithm::Winograd);
  EXPECT_EQ(conv.backward_weights_algorithm({1, 4, 8, 8}), ConvAlgorithm::Winograd);
  EXPECT_EQ(pointwise.backward_weights_algorithm({1, 4, 8, 8}), ConvAlgorithm::Im2col);
  EXPECT_EQ(strided.backward_weights_algorithm({1, 4, 8, 8}), ConvAlgorithm::Im2col);
  Conv2d wide_pad({4, 4, 3, 1, 3, true});
  wide_pad.set_algorithm(ConvAlgorithm::Winograd);
  EXPECT_EQ(wide_pad.forward_algorithm({1, 4, 8, 8}), ConvAlgorithm::Winograd);
  EXPECT_EQ(wide_pad.backward_data_algorithm({1, 4, 8, 8}), ConvAlgorithm::Im2col);
  EXPECT_EQ(wide_pad.backward_weights_algorithm({1, 4, 8, 8}), ConvAlgorithm::Winograd);
  // Auto's training rule (winograd.h): channels >= 16, >= 32 output tiles in the batch
  // (2 x 4 x 4 tiles at 13x16 -- the last tile row clipped -- and 2 x 3 x 4 at 12x16),
  // Cin Cout tiles >= 3 2^16 (16 x 16 x 32 is not: a 16-channel layer needs 768 tiles).
  Conv2d tiny({16, 16, 3, 1, 1, false});
  tiny.set_algorithm(ConvAlgorithm::Auto);
  EXPECT_EQ(tiny.backward_data_algorithm({2, 16, 13, 16}), ConvAlgorithm::Im2col);
  EXPECT_EQ(tiny.backward_data_algorithm({12, 16, 32, 32}), ConvAlgorithm::Winograd);
  Conv2d mid({128, 128, 3, 1, 1, false});
  mid.set_algorithm(ConvAlgorithm::Auto);
  EXPECT_EQ(mid.backward_weights_algorithm({2, 128, 13, 16}), ConvAlgorithm::Winograd);
  EXPECT_EQ(mid.backward_data_algorithm({2, 128, 13, 16}), ConvAlgorithm::Winograd);
  EXPECT_EQ(mid.forward_algorithm({2, 128, 13, 16}), ConvAlgorithm::Winograd);
  EXPECT_EQ(mid.backward_weights_algorithm({2, 128, 12, 16}), ConvAlgorithm::Im2col);
  EXPECT_EQ(mid.backward_data_algorithm({2, 128, 12, 16}), ConvAlgorithm::Im2col);
  EXPECT_EQ(mid.forward_algorithm({2, 128, 12, 16}), ConvAlgorithm::Im2col);  // training
  // Training also needs >= 75 % of the tiles' outputs inside the image: 10x10 uses 69 %.
  Conv2d small({32, 64, 3, 1, 1, false});
  small.set_algorithm(ConvAlgorithm::Auto);
  EXPECT_EQ(small.backward_data_algorithm({16, 32, 10, 10}), ConvAlgorithm::Im2col);
  EXPECT_EQ(small.backward_weights_algorithm({16, 32, 10, 10}), ConvAlgorithm::Im2col);
  EXPECT_EQ(small.backward_data_algorithm({16, 32, 12, 12}), ConvAlgorithm::Winograd);
  // Inference keeps the transform: fewer tiles do (Cin Cout tiles >= 2^16, >= 60 % used).
  Conv2d wide({64, 64, 3, 1, 1, false});
  wide.set_algorithm(ConvAlgorithm::Auto);
  EXPECT_EQ(wide.forward_algorithm({1, 64, 16, 16}), ConvAlgorithm::Im2col);  // training
  wide.set_training(false);
  EXPECT_EQ(wide.forward_algorithm({1, 64, 16, 16}), ConvAlgorithm::Winograd);  // 16 tiles
  EXPECT_EQ(wide.forward_algorithm({1, 64, 12, 12}), ConvAlgorithm::Im2col);    // 9 tiles
  EXPECT_EQ(wide.forward_algorithm({8, 64, 5, 5}), ConvAlgorithm::Im2col);      // 39 % used
  // ... up to a transform of 96 MiB: Darknet's 13x13 512 -> 1024 (72 MiB) runs Winograd,
  // a 1024 -> 768 layer (108 MiB) stays im2col; and with at least 5 tiles in the batch:
  // ResNet's 4x4 layer is 1 tile per image.
  const auto inference_choice = [](int64_t cin, int64_t cout, const nn::Shape& input) {
    Conv2d conv({cin, cout, 3, 1, 1, false});
    conv.set_algorithm(ConvAlgorithm::Auto);
    conv.set_training(false);
    return conv.forward_algorithm(input);
  };
  EXPECT_EQ(inference_choice(512, 1024, {1, 512, 13, 13}), ConvAlgorithm::Winograd);
  EXPECT_EQ(inference_choice(1024, 768, {1, 1024, 13, 13}), ConvAlgorithm::Im2col);
  EXPECT_EQ(inference_choice(512, 512, {4, 512, 4, 4}), ConvAlgorithm::Im2col);
  EXPECT_EQ(inference_choice(512, 512, {5, 512, 4, 4}), ConvAlgorithm::Winograd);
  Conv2d narrow({8, 16, 3, 1, 1, false});
  narrow.set_algorithm(ConvAlgorithm::Auto);
  EXPECT_EQ(narrow.backward_weights_algorithm({2, 8, 32, 32}), ConvAlgorithm::Im2col);
}

// The rule of conv2d.h for what inference keeps (Winograd's transform; with Eigen, the
// packed operand of either algorithm), on every GEMM kernel.
TEST(Conv2d, InferenceKeepsWeightOperandsUntilInvalidated) {
  for (const ConvAlgorithm a : {ConvAlgorithm::Im2col, ConvAlgorithm::Winograd})
    for (const nn::GemmKernel k : {nn::GemmKernel::Eigen, nn::GemmKernel::EigenProduct})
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
