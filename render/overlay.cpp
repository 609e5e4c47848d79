#include "render/overlay.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <stdexcept>

#include "render/font5x7.h"

namespace cullnet::render {

namespace {

void require_rgb(const Image& img, const char* what) {
  if (img.channels != 3 ||
      img.data.size() != static_cast<size_t>(img.width) * img.height * img.channels)
    throw std::invalid_argument(std::string(what) + ": need a 3-channel image, got " +
                                std::to_string(img.channels) + " channels");
}

void put(Image& img, int x, int y, Rgb c) {
  if (x < 0 || y < 0 || x >= img.width || y >= img.height) return;
  uint8_t* p = img.pixel(x, y);
  p[0] = c.r, p[1] = c.g, p[2] = c.b;
}

void stamp(Image& img, int x, int y, Rgb c, int thickness) {
  const int lo = -(thickness - 1) / 2;
  for (int dy = lo; dy < lo + thickness; ++dy)
    for (int dx = lo; dx < lo + thickness; ++dx) put(img, x + dx, y + dy, c);
}

// Liang-Barsky: clips a + s (b - a), s in [0, 1], to [xmin, xmax] x [ymin, ymax].
bool clip_segment(Eigen::Vector2d& a, Eigen::Vector2d& b, double xmin, double xmax, double ymin,
                  double ymax) {
  const Eigen::Vector2d d = b - a;
  double s0 = 0, s1 = 1;
  const double p[4] = {-d.x(), d.x(), -d.y(), d.y()};
  const double q[4] = {a.x() - xmin, xmax - a.x(), a.y() - ymin, ymax - a.y()};
  for (int i = 0; i < 4; ++i) {
    if (p[i] == 0) {
      if (q[i] < 0) return false;  // parallel and outside
      continue;
    }
    const double r = q[i] / p[i];
    if (p[i] < 0)
      s0 = std::max(s0, r);
    else
      s1 = std::min(s1, r);
    if (s0 > s1) return false;
  }
  const Eigen::Vector2d a0 = a;
  a = a0 + s0 * d;
  b = a0 + s1 * d;
  return true;
}

}  // namespace

void draw_line(Image& img, const Eigen::Vector2d& a_in, const Eigen::Vector2d& b_in, Rgb color,
               int thickness) {
  require_rgb(img, "draw_line");
  if (thickness < 1) throw std::invalid_argument("draw_line: thickness must be >= 1");
  if (!a_in.allFinite() || !b_in.allFinite() || img.empty()) return;
  Eigen::Vector2d a = a_in, b = b_in;
  // Clip to the pixel centres' range, so that rounding keeps every point in the image.
  if (!clip_segment(a, b, 0, img.width - 1, 0, img.height - 1)) return;
  int x0 = static_cast<int>(std::lround(a.x())), y0 = static_cast<int>(std::lround(a.y()));
  const int x1 = static_cast<int>(std::lround(b.x())), y1 = static_cast<int>(std::lround(b.y()));
  // Bresenham, all octants.
  const int dx = std::abs(x1 - x0), dy = -std::abs(y1 - y0);
  const int sx = x0 < x1 ? 1 : -1, sy = y0 < y1 ? 1 : -1;
  int err = dx + dy;
  while (true) {
    stamp(img, x0, y0, color, thickness);
    if (x0 == x1 && y0 == y1) break;
    const int e2 = 2 * err;
    if (e2 >= dy) err += dy, x0 += sx;
    if (e2 <= dx) err += dx, y0 += sy;
  }
}

void draw_box(Image& img, const Eigen::Matrix2Xd& points, Rgb color, int thickness) {
  if (points.cols() != 8 && points.cols() != 9)
    throw std::invalid_argument("draw_box: need (2, 9) keypoints or (2, 8) corners, got (2, " +
                                std::to_string(points.cols()) + ")");
  const int first = points.cols() == 9 ? 1 : 0;
  for (int j = 0; j < 8; ++j)
    for (int bit : {1, 2, 4})
      if (!(j & bit))
        draw_line(img, points.col(first + j), points.col(first + (j | bit)), color, thickness);
}

void draw_mask_contour(Image& img, const Mask& mask, Rgb color) {
  require_rgb(img, "draw_mask_contour");
  const PixelBox area = intersect(mask.window, PixelBox::of_size(img.width, img.height));
  for (int y = area.y0; y < area.y1; ++y)
    for (int x = area.x0; x < area.x1; ++x)
      if (mask.at(x, y) &&
          (!mask.at(x - 1, y) || !mask.at(x + 1, y) || !mask.at(x, y - 1) || !mask.at(x, y + 1)))
        put(img, x, y, color);
}

int text_width(const std::string& text, int scale) {
  return static_cast<int>(text.size()) * font::kCellWidth * scale;
}
int text_height(int scale) {
  return font::kCellHeight * scale;
}

void draw_text(Image& img, int x, int y, const std::string& text, Rgb color, int scale) {
  require_rgb(img, "draw_text");
  if (scale < 1 || scale > 64) throw std::invalid_argument("draw_text: scale must be in [1, 64]");
  for (char ch : text)  // all or nothing
    if (!font::glyph(ch))
      throw std::invalid_argument(std::string("draw_text: the font has no glyph for '") + ch +
                                  "' (code " + std::to_string(static_cast<unsigned char>(ch)) +
                                  ") in \"" + text + "\"");
  for (size_t i = 0; i < text.size(); ++i) {
    const font::Glyph* g = font::glyph(text[i]);
    if (!g)
      throw std::invalid_argument(std::string("draw_text: the font has no glyph for '") + text[i] +
                                  "' (code " + std::to_string(static_cast<unsigned char>(text[i])) +
                                  ") in \"" + text + "\"");
    const int gx = x + static_cast<int>(i) * font::kCellWidth * scale;
    for (int r = 0; r < font::kGlyphHeight; ++r)
      for (int c = 0; c < font::kGlyphWidth; ++c)
        if ((*g)[r] >> (font::kGlyphWidth - 1 - c) & 1)
          for (int sy = 0; sy < scale; ++sy)
            for (int sx = 0; sx < scale; ++sx)
              put(img, gx + c * scale + sx, y + r * scale + sy, color);
  }
}

}  // namespace cullnet::render
