#include "render/overlay.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "render/font5x7.h"
#include "render/image.h"

namespace cullnet::render {
namespace {

const Rgb kRed{255, 0, 0}, kGreen{0, 255, 0};

bool is(const Image& img, int x, int y, Rgb c) {
  const uint8_t* p = img.pixel(x, y);
  return p[0] == c.r && p[1] == c.g && p[2] == c.b;
}

int count(const Image& img, Rgb c) {
  int n = 0;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x) n += is(img, x, y, c);
  return n;
}

TEST(Overlay, LinesHitExactPixels) {
  Image img(64, 48, 3);
  draw_line(img, {5, 7}, {20, 7}, kRed);
  for (int x = 5; x <= 20; ++x) EXPECT_TRUE(is(img, x, 7, kRed)) << x;
  EXPECT_EQ(count(img, kRed), 16);
  Image diag(64, 48, 3);
  draw_line(diag, {30, 30}, {10, 10}, kGreen);
  for (int i = 10; i <= 30; ++i) EXPECT_TRUE(is(diag, i, i, kGreen)) << i;
  EXPECT_EQ(count(diag, kGreen), 21);
  // A steep line has one pixel per row.
  Image steep(64, 48, 3);
  draw_line(steep, {10, 2}, {14, 40}, kRed);
  EXPECT_EQ(count(steep, kRed), 39);
  for (int y = 2; y <= 40; ++y) {
    int row = 0;
    for (int x = 0; x < 64; ++x) row += is(steep, x, y, kRed);
    EXPECT_EQ(row, 1) << y;
  }
  Image thick(64, 48, 3);
  draw_line(thick, {5, 20}, {15, 20}, kRed, 3);
  EXPECT_EQ(count(thick, kRed), (11 + 2) * 3);  // the brush reaches one pixel past each end
}

TEST(Overlay, LinesAreClippedToTheImage) {
  Image img(64, 48, 3);
  draw_line(img, {-1e12, 10}, {1e12, 10}, kRed);  // clipped first: no endless loop
  EXPECT_EQ(count(img, kRed), 64);
  Image part(64, 48, 3);
  draw_line(part, {-20, -20}, {10, 10}, kRed);
  EXPECT_EQ(count(part, kRed), 11);
  EXPECT_TRUE(is(part, 0, 0, kRed));
  Image none(64, 48, 3);
  draw_line(none, {-5, -5}, {-1, 100}, kRed);
  draw_line(none, {70, 0}, {100, 40}, kRed);
  draw_line(none, {NAN, 0}, {10, 10}, kRed);
  EXPECT_EQ(count(none, kRed), 0);
}

TEST(Overlay, BoxEdgesJoinCornersDifferingInOneBit) {
  // Corner j in a layout where every pair of corners is distinct and no non-edge passes
  // through a checked midpoint.
  Eigen::Matrix2Xd kp(2, 9);
  kp.col(0) << 150, 120;
  for (int j = 0; j < 8; ++j)
    kp.col(1 + j) << 40 + 160 * ((j >> 2) & 1) + 50 * (j & 1),
        30 + 140 * ((j >> 1) & 1) + 35 * (j & 1);
  Image img(320, 240, 3);
  draw_box(img, kp, kGreen);
  for (int j = 0; j < 8; ++j)
    for (int k = j + 1; k < 8; ++k) {
      const Eigen::Vector2d mid = 0.5 * (kp.col(1 + j) + kp.col(1 + k));
      const int x = static_cast<int>(std::lround(mid.x())),
                y = static_cast<int>(std::lround(mid.y()));
      const int bits = j ^ k;
      const bool edge = bits == 1 || bits == 2 || bits == 4;
      bool near = false;  // the midpoint pixel or a neighbour (rounding)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) near |= is(img, x + dx, y + dy, kGreen);
      EXPECT_EQ(near, edge) << j << "-" << k;
    }
  // Corners only (2, 8) give the same drawing; a second colour goes over the first.
  Image img8(320, 240, 3);
  draw_box(img8, kp.rightCols(8), kGreen);
  EXPECT_EQ(img8.data, img.data);
  draw_box(img, kp.rightCols(8), kRed);
  EXPECT_EQ(count(img, kGreen), 0);
  EXPECT_THROW(draw_box(img, kp.leftCols(5), kRed), std::invalid_argument);
}

TEST(Overlay, MaskContourIsTheBoundaryRing) {
  Mask m;
  m.reset({10, 10, 30, 25});  // the mask's window
  for (int y = 12; y < 22; ++y)
    for (int x = 14; x < 24; ++x) m.data[(y - 10) * 20 + (x - 10)] = 1;
  Image img(64, 48, 3);
  draw_mask_contour(img, m, kRed);
  EXPECT_EQ(count(img, kRed), 4 * 9);
  EXPECT_TRUE(is(img, 14, 12, kRed));
  EXPECT_TRUE(is(img, 23, 21, kRed));
  EXPECT_FALSE(is(img, 15, 13, kRed));
  EXPECT_FALSE(is(img, 13, 12, kRed));
}

TEST(Overlay, TextDrawsGlyphBitmaps) {
  Image img(80, 20, 3);
  draw_text(img, 2, 3, "0.9", kRed);
  const font::Glyph& zero = *font::glyph('0');
  for (int r = 0; r < 7; ++r)
    for (int c = 0; c < 5; ++c)
      EXPECT_EQ(is(img, 2 + c, 3 + r, kRed), ((zero[r] >> (4 - c)) & 1) != 0);
  // '.' in the second cell: two 2 x 2 dots' worth of pixels at rows 5..6, columns 1..2.
  EXPECT_TRUE(is(img, 2 + 6 + 1, 3 + 5, kRed));
  EXPECT_FALSE(is(img, 2 + 6 + 1, 3 + 4, kRed));
  EXPECT_EQ(text_width("0.9"), 18);
  // Scale 2 doubles every pixel; lowercase equals capitals.
  Image a(80, 20, 3), b(80, 20, 3), c(80, 20, 3);
  draw_text(a, 0, 0, "CONF: 87%", kGreen);
  draw_text(b, 0, 0, "conf: 87%", kGreen);
  EXPECT_EQ(a.data, b.data);
  draw_text(c, 0, 0, "7", kGreen, 2);
  EXPECT_EQ(count(c, kGreen), 4 * 11);  // '7' has 11 pixels
  // Text leaving the image is clipped.
  Image edge(10, 10, 3);
  draw_text(edge, 7, 5, "88", kRed);
  EXPECT_GT(count(edge, kRed), 0);
  EXPECT_THROW(draw_text(edge, 0, 0, "a&b", kRed), std::invalid_argument);
}

TEST(ImageIo, PngRoundTripAndErrors) {
  const auto dir = std::filesystem::temp_directory_path() / "cullnet_render_test";
  std::filesystem::create_directories(dir);
  Image img(31, 17, 3);
  for (size_t i = 0; i < img.data.size(); ++i) img.data[i] = static_cast<uint8_t>(i * 7);
  const std::string path = (dir / "round.png").string();
  save_image(path, img);
  const Image back = load_image(path);
  EXPECT_EQ(back.width, 31);
  EXPECT_EQ(back.height, 17);
  EXPECT_EQ(back.channels, 3);
  EXPECT_EQ(back.data, img.data);  // RGB order kept (the file is BGR inside)
  const Image gray = load_image(path, true);
  EXPECT_EQ(gray.channels, 1);
  Image g(5, 4, 1, 77);
  save_image((dir / "gray.png").string(), g);
  EXPECT_EQ(load_image((dir / "gray.png").string(), true).data, g.data);
  EXPECT_THROW(load_image((dir / "missing.png").string()), std::runtime_error);
  EXPECT_THROW(save_image((dir / "noext").string(), img), std::runtime_error);
  EXPECT_THROW(save_image((dir / "empty.png").string(), Image()), std::runtime_error);
  try {
    load_image((dir / "missing.png").string());
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("missing.png"), std::string::npos);
  }
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace cullnet::render
