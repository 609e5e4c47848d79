// The fast convolution paths on the two networks' layer shapes (channels and images
// scaled down to keep the suite fast), each algorithm with each GEMM kernel (gemm.h)
// against the double reference, forward and both gradients, in training and inference.
// Error bounds: conv_test_util.h.
#include <gtest/gtest.h>

#include <string>
#include <tuple>

#include "nn/kernels/gemm.h"
#include "nn/layers/conv2d.h"
#include "tests/nn/conv_test_util.h"

namespace cullnet::test {
namespace {

using nn::Conv2d;
using nn::ConvAlgorithm;
using nn::Tensor;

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
                       ::testing::Values(nn::GemmKernel::Eigen, nn::GemmKernel::EigenProduct)),
    case_name);

}  // namespace
}  // namespace cullnet::test
