// 8-bit images as the project passes them around: interleaved channels, row-major,
// (H, W, C) with C fastest -- the layout of image files, not of tensors (tensors are
// NCHW; render/patch.h converts). Pixel (x, y) channel c is data[(y * width + x) * channels + c].
// Colour images are RGB (not OpenCV's BGR: load/save convert).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace cullnet::render {

struct Image {
  int width = 0, height = 0, channels = 0;
  std::vector<uint8_t> data;

  Image() = default;
  Image(int w, int h, int c, uint8_t value = 0)
      : width(w), height(h), channels(c), data(static_cast<size_t>(w) * h * c, value) {}
  bool empty() const { return data.empty(); }
  uint8_t* pixel(int x, int y) { return &data[(static_cast<size_t>(y) * width + x) * channels]; }
  const uint8_t* pixel(int x, int y) const {
    return &data[(static_cast<size_t>(y) * width + x) * channels];
  }
};

// Reads PNG/JPEG/... through OpenCV's imgcodecs as RGB (channels 3) or, with
// grayscale = true, one channel. Throws std::runtime_error naming the file.
Image load_image(const std::string& path, bool grayscale = false);
// Writes by extension (.png, .jpg); atomically (temporary file + rename). Throws on failure.
void save_image(const std::string& path, const Image& image);

}  // namespace cullnet::render
