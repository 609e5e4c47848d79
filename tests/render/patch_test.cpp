#include "render/patch.h"

#include <gtest/gtest.h>

#include <random>

#include "fixtures.h"
#include "render/primitives.h"

namespace cullnet::render {
namespace {

using testing::make_pose;
using testing::vga_camera;

Image random_image(int w, int h, unsigned seed) {
  std::mt19937 rng(seed);
  Image img(w, h, 3);
  for (auto& v : img.data) v = static_cast<uint8_t>(rng() & 255);
  return img;
}

float normalised(const Image& img, int x, int y, int c) {
  const float mean[3] = {0.485f, 0.456f, 0.406f}, stddev[3] = {0.229f, 0.224f, 0.225f};
  return (img.pixel(x, y)[c] / 255.0f - mean[c]) / stddev[c];
}

// Half-size 0.112 m at 1 m: u in [264, 376] on pixel centres -> box {264, 184, 376, 296},
// exactly 112 x 112.
const pose::Mesh& quad112() {
  static const pose::Mesh m = make_grid_quad(0.112, 0.112);
  return m;
}

TEST(Patch, OneToOneCropCopiesNormalisedPixels) {
  const Image img = random_image(640, 480, 1);
  PatchExtractor ex;
  nn::Tensor batch;
  std::vector<PatchInfo> info;
  ex.extract(img, quad112(), vga_camera(), {make_pose({0, 0, 0}, {0, 0, 1})}, batch, info);
  ASSERT_EQ(batch.shape(), (nn::Shape{1, 4, 112, 112}));
  ASSERT_EQ(info.size(), 1u);
  EXPECT_EQ(info[0].status, PatchStatus::kOk);
  EXPECT_EQ(info[0].mask_box, (PixelBox{264, 184, 376, 296}));
  for (int i = 0; i < 112; ++i)
    for (int j = 0; j < 112; ++j) {
      for (int c = 0; c < 3; ++c)
        ASSERT_NEAR(batch.at(0, c, i, j), normalised(img, 264 + j, 184 + i, c), 1e-5)
            << i << "," << j;
      ASSERT_EQ(batch.at(0, 3, i, j), 1.0f);
    }
}

TEST(Patch, HalfScaleAveragesTwoByTwo) {
  // Twice the size: 224 x 224 box {208, 128, 432, 352}; output (i, j) samples
  // x = 208 + 2 j + 0.5: the mean of each 2 x 2 block.
  const Image img = random_image(640, 480, 2);
  PatchExtractor ex;
  nn::Tensor batch;
  std::vector<PatchInfo> info;
  ex.extract(img, make_grid_quad(0.224, 0.224), vga_camera(), {make_pose({0, 0, 0}, {0, 0, 1})},
             batch, info);
  ASSERT_EQ(info[0].mask_box, (PixelBox{208, 128, 432, 352}));
  for (int i = 0; i < 112; i += 3)
    for (int j = 0; j < 112; j += 5)
      for (int c = 0; c < 3; ++c) {
        const int x = 208 + 2 * j, y = 128 + 2 * i;
        const float expect =
            0.25f * (normalised(img, x, y, c) + normalised(img, x + 1, y, c) +
                     normalised(img, x, y + 1, c) + normalised(img, x + 1, y + 1, c));
        ASSERT_NEAR(batch.at(0, c, i, j), expect, 1e-5);
      }
}

TEST(Patch, MaskChannelFollowsSilhouetteAndPadding) {
  // A sphere: the patch's mask channel is a disc touching all four sides; with padding
  // 0.25 it shrinks to the middle half.
  const Image img = random_image(640, 480, 3);
  const pose::Mesh sphere = make_icosphere(0.05, 3);
  const pose::Pose pose = make_pose({0.1, 0.2, 0}, {0.01, 0.02, 0.5});
  PatchOptions opt;
  opt.size = 64;
  PatchExtractor tight(opt);
  opt.padding = 0.25;
  PatchExtractor padded(opt);
  nn::Tensor a, b;
  std::vector<PatchInfo> ia, ib;
  tight.extract(img, sphere, vga_camera(), {pose}, a, ia);
  padded.extract(img, sphere, vga_camera(), {pose}, b, ib);
  ASSERT_EQ(a.shape(), (nn::Shape{1, 4, 64, 64}));
  EXPECT_EQ(ia[0].mask_box, ib[0].mask_box);
  const double w = ia[0].mask_box.width();
  EXPECT_DOUBLE_EQ(ib[0].crop_x0, ia[0].mask_box.x0 - 0.25 * w);
  EXPECT_DOUBLE_EQ(ib[0].crop_x1, ia[0].mask_box.x1 + 0.25 * w);
  EXPECT_EQ(a.at(0, 3, 32, 32), 1.0f);
  EXPECT_EQ(a.at(0, 3, 0, 0), 0.0f);
  float left = 0, right = 0;  // the disc touches both sides near the middle rows
  for (int i = 24; i < 40; ++i) left += a.at(0, 3, i, 0), right += a.at(0, 3, i, 63);
  EXPECT_GT(left, 0);
  EXPECT_GT(right, 0);
  EXPECT_EQ(b.at(0, 3, 32, 8), 0.0f);  // padded: the left sixth is background
  EXPECT_EQ(b.at(0, 3, 32, 32), 1.0f);
  double sum_a = 0, sum_b = 0;
  for (int i = 0; i < 64 * 64; ++i) {
    sum_a += a[3 * 64 * 64 + i];
    sum_b += b[3 * 64 * 64 + i];
  }
  EXPECT_NEAR(sum_a / (64 * 64), M_PI / 4, 0.03);
  EXPECT_NEAR(sum_b / (64 * 64), M_PI / 4 / 2.25, 0.03);
}

TEST(Patch, CropLeavingImageIsPaddedWithMean) {
  // The quad112 box moved 300 px left: {-36, 184, 76, 296}; columns x < 0 are outside.
  const Image img = random_image(640, 480, 4);
  PatchExtractor ex;
  nn::Tensor batch;
  std::vector<PatchInfo> info;
  ex.extract(img, quad112(), vga_camera(), {make_pose({0, 0, 0}, {-0.6, 0, 1})}, batch, info);
  ASSERT_EQ(info[0].status, PatchStatus::kOk);
  ASSERT_EQ(info[0].mask_box, (PixelBox{-36, 184, 76, 296}));
  for (int i = 0; i < 112; i += 7) {
    for (int j = 0; j < 36; ++j) {
      for (int c = 0; c < 3; ++c) ASSERT_EQ(batch.at(0, c, i, j), 0.0f) << j;
      ASSERT_EQ(batch.at(0, 3, i, j), 1.0f);  // the rendered mask goes on
    }
    for (int c = 0; c < 3; ++c)
      ASSERT_NEAR(batch.at(0, c, i, 40), normalised(img, 4, 184 + i, c), 1e-5);
  }
}

TEST(Patch, EmptyAndOffImageProposalsAreFlaggedZeros) {
  const Image img = random_image(640, 480, 5);
  PatchExtractor ex;
  nn::Tensor batch;
  std::vector<PatchInfo> info;
  const std::vector<pose::Pose> poses = {
      make_pose({0, 0, 0}, {0, 0, 1}),      // in view
      make_pose({0, 0, 0}, {0, 0, -1}),     // behind the camera
      make_pose({0, 0, 0}, {1.2, 0, 1}),    // rendered right of the image
      make_pose({0, 0, 0}, {50, 0, 1}),     // far off: nothing within the render limit
      make_pose({0, 0, 0}, {0.1, 0.1, 2}),  // in view
      make_pose({0, 0, 0}, {0, 0.7, 1}),    // below the image
  };
  ex.extract(img, quad112(), vga_camera(), poses, batch, info);
  ASSERT_EQ(batch.shape(), (nn::Shape{6, 4, 112, 112}));
  const PatchStatus expect[6] = {PatchStatus::kOk,       PatchStatus::kEmptyMask,
                                 PatchStatus::kOffImage, PatchStatus::kEmptyMask,
                                 PatchStatus::kOk,       PatchStatus::kOffImage};
  for (int n = 0; n < 6; ++n) {
    EXPECT_EQ(info[n].status, expect[n]) << n << ": " << to_string(info[n].status);
    double sum = 0;
    for (int64_t i = 0; i < 4 * 112 * 112; ++i) sum += std::abs(batch[n * 4 * 112 * 112 + i]);
    if (expect[n] == PatchStatus::kOk)
      EXPECT_GT(sum, 1000) << n;
    else
      EXPECT_EQ(sum, 0.0) << n;
  }
  // The batch tensor is reused: same buffer on the next call, and fewer proposals fit.
  const float* before = batch.data();
  ex.extract(img, quad112(), vga_camera(), {poses[4], poses[0]}, batch, info);
  EXPECT_EQ(batch.data(), before);
  EXPECT_EQ(batch.shape(), (nn::Shape{2, 4, 112, 112}));
  EXPECT_EQ(info.size(), 2u);
}

TEST(Patch, BadInputThrows) {
  PatchOptions opt;
  opt.size = 0;
  EXPECT_THROW(PatchExtractor{opt}, std::invalid_argument);
  PatchExtractor ex;
  nn::Tensor batch;
  std::vector<PatchInfo> info;
  EXPECT_THROW(ex.extract(Image(640, 480, 1), quad112(), vga_camera(), {pose::Pose{}}, batch, info),
               std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::render
