// Binary masks and pixel boxes, in image coordinates: pixel (x, y) has its CENTRE at
// the integer point (x, y) (pose/camera.h convention).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace cullnet::render {

// The pixels [x0, x1) x [y0, y1). Empty when x1 <= x0 or y1 <= y0.
struct PixelBox {
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;

  static PixelBox of_size(int width, int height) { return {0, 0, width, height}; }
  int width() const { return x1 - x0; }
  int height() const { return y1 - y0; }
  bool empty() const { return x1 <= x0 || y1 <= y0; }
  bool contains(int x, int y) const { return x >= x0 && x < x1 && y >= y0 && y < y1; }
  bool operator==(const PixelBox& o) const {
    return x0 == o.x0 && y0 == o.y0 && x1 == o.x1 && y1 == o.y1;
  }
};

// Intersection; an empty box when they do not overlap.
PixelBox intersect(const PixelBox& a, const PixelBox& b);

// A binary mask over a window of the image. data is (window.height(), window.width()),
// row-major, 1 inside and 0 outside; bbox is the tight box of the set pixels (image
// coordinates), empty when none is set.
struct Mask {
  PixelBox window;
  std::vector<uint8_t> data;
  PixelBox bbox;

  // Sets the window and clears every pixel; keeps the buffer's capacity.
  void reset(const PixelBox& w);
  // Pixel (x, y) in IMAGE coordinates; 0 outside the window.
  uint8_t at(int x, int y) const {
    return window.contains(x, y)
               ? data[static_cast<size_t>(y - window.y0) * window.width() + (x - window.x0)]
               : 0;
  }
  int64_t count() const;  // number of set pixels
};

// The tight box of the set pixels by scanning the whole mask (the plain reference for
// the box the rasterisers keep while they fill).
PixelBox tight_bbox(const Mask& mask);

}  // namespace cullnet::render
