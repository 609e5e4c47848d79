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

// Largest image side accepted from a file, and the largest pixel count (width x height):
// a PNG or JPEG header declaring more is refused before OpenCV allocates anything (a
// 100-byte PNG can declare 2^31 x 2^31 pixels). 16384 is 4x the largest camera frame
// the datasets hold; 2^27 pixels are 400 MB of RGB.
constexpr int kMaxImageSide = 16384;
constexpr int64_t kMaxImagePixels = int64_t{1} << 27;

// Reads PNG/JPEG/WebP through OpenCV's imgcodecs as RGB (channels 3) or, with
// grayscale = true, one channel. Throws std::runtime_error naming the file.
Image load_image(const std::string& path, bool grayscale = false);
// The same from the file's bytes; `source` names them in messages. Only PNG, JPEG and
// WebP are decoded (by their first bytes, whatever the name says); their headers are
// checked against kMaxImageSide / kMaxImagePixels before decoding.
Image decode_image(const std::vector<uint8_t>& bytes, const std::string& source,
                   bool grayscale = false);
// Writes by extension (.png, .jpg); atomically (temporary file + rename). Throws on failure.
void save_image(const std::string& path, const Image& image);

}  // namespace cullnet::render
