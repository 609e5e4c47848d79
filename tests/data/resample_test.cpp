#include "data/resample.h"

#include <gtest/gtest.h>

#include "data/random.h"

namespace cullnet::data {
namespace {

render::Image random_image(int w, int h, int c, uint64_t seed) {
  render::Image im(w, h, c);
  Rng rng(seed);
  for (auto& v : im.data) v = static_cast<uint8_t>(rng.below(256));
  return im;
}

struct Case {
  int sw, sh, dw, dh, c;
  AxisMap mx, my;
  Interp interp;
};

// Fast path against the per-pixel reference: resizes up and down, odd sizes, 1 and 4
// channels, shifts that push part of the output outside the source (fill), nearest.
TEST(Resample, FastPathMatchesReference) {
  const uint8_t fill[4] = {1, 2, 3, 4};
  const Case cases[] = {
      {640,
       480,
       416,
       416,
       3,
       {640.0 / 416, 0.5 * 640 / 416 - 0.5},
       {480.0 / 416, 0.5 * 480 / 416 - 0.5},
       Interp::kBilinear},
      {31, 17, 64, 40, 3, {31.0 / 64, 0.1}, {17.0 / 40, -0.3}, Interp::kBilinear},
      {33, 21, 13, 7, 1, {2.5, 0.7}, {3.0, 0.2}, Interp::kBilinear},
      {50, 40, 50, 40, 3, {0.8, 12.3}, {1.2, -9.1}, Interp::kBilinear},
      {50, 40, 45, 41, 4, {1.1, -20}, {0.9, 15}, Interp::kBilinear},
      {50, 40, 45, 41, 1, {1.1, -20}, {0.9, 15}, Interp::kNearest},
      {1, 1, 5, 3, 3, {0.2, 0}, {0.3, 0}, Interp::kBilinear},
  };
  for (const Case& k : cases) {
    const render::Image src = random_image(k.sw, k.sh, k.c, k.sw * 131 + k.dh);
    render::Image fast(k.dw, k.dh, k.c), ref(k.dw, k.dh, k.c);
    resample(src, k.mx, k.my, k.interp, fill, fast);
    resample_reference(src, k.mx, k.my, k.interp, fill, ref);
    EXPECT_EQ(fast.data, ref.data) << k.sw << "x" << k.sh << " -> " << k.dw << "x" << k.dh;
  }
}

TEST(Resample, SwitchSelectsReference) {
  const render::Image src = random_image(20, 10, 3, 1);
  set_resample_fast_path(false);
  EXPECT_FALSE(resample_fast_path());
  const render::Image a = resize_bilinear(src, 13, 7);
  set_resample_fast_path(true);
  const render::Image b = resize_bilinear(src, 13, 7);
  EXPECT_EQ(a.data, b.data);
}

TEST(Resample, IdentityAndConstant) {
  const render::Image src = random_image(23, 11, 3, 2);
  EXPECT_EQ(resize_bilinear(src, 23, 11).data, src.data);
  render::Image flat(40, 30, 3, 77);
  for (uint8_t v : resize_bilinear(flat, 17, 9).data) EXPECT_EQ(v, 77);
}

// Pixel centres are aligned: a 2x downscale averages 2x2 blocks exactly.
TEST(Resample, HalvingAveragesBlocks) {
  render::Image src(4, 2, 1);
  src.data = {0, 100, 10, 30, 200, 100, 50, 70};
  const render::Image d = resize_bilinear(src, 2, 1);
  EXPECT_EQ(d.data[0], 100);  // (0 + 100 + 200 + 100) / 4
  EXPECT_EQ(d.data[1], 40);   // (10 + 30 + 50 + 70) / 4
}

TEST(Resample, OutsideGetsFill) {
  const render::Image src(10, 10, 1, 200);
  render::Image dst(10, 10, 1);
  const uint8_t fill = 9;
  resample(src, {1, 5}, {1, 0}, Interp::kBilinear, &fill, dst);  // shifted left by 5
  EXPECT_EQ(dst.pixel(4, 3)[0], 200);                            // source x = 9
  EXPECT_EQ(dst.pixel(5, 3)[0], 9);  // source x = 10, beyond the half-pixel border
}

}  // namespace
}  // namespace cullnet::data
