// The im2col convolution passes (nn/kernels/conv_im2col.h) at 1, 2 and 3 threads, on the
// shapes that pick each of their paths, against the double reference.
#include "nn/kernels/conv_im2col.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <cstddef>

#include "nn/layers/conv2d.h"
#include "tests/nn/conv_test_util.h"

namespace cullnet::test {
namespace {

using nn::Conv2d;
using nn::ConvAlgorithm;
using nn::Tensor;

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

}  // namespace
}  // namespace cullnet::test
