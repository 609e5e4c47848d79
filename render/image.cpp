#include "render/image.h"

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>

namespace cullnet::render {

Image load_image(const std::string& path, bool grayscale) {
  cv::Mat m;
  try {
    m = cv::imread(path, grayscale ? cv::IMREAD_GRAYSCALE : cv::IMREAD_COLOR);
  } catch (const cv::Exception& e) {
    throw std::runtime_error("load_image: cannot read " + path + ": " + e.what());
  }
  if (m.empty()) throw std::runtime_error("load_image: cannot read image file " + path);
  if (m.depth() != CV_8U)
    throw std::runtime_error("load_image: " + path + " is not an 8-bit image");
  const int c = m.channels();
  Image img(m.cols, m.rows, c);
  for (int y = 0; y < m.rows; ++y) {
    const uint8_t* src = m.ptr<uint8_t>(y);
    uint8_t* dst = img.pixel(0, y);
    if (c == 3) {
      for (int x = 0; x < m.cols; ++x) {  // BGR -> RGB
        dst[3 * x + 0] = src[3 * x + 2];
        dst[3 * x + 1] = src[3 * x + 1];
        dst[3 * x + 2] = src[3 * x + 0];
      }
    } else {
      std::copy(src, src + static_cast<size_t>(m.cols) * c, dst);
    }
  }
  return img;
}

void save_image(const std::string& path, const Image& image) {
  if (image.empty() || image.width <= 0 || image.height <= 0)
    throw std::runtime_error("save_image: empty image for " + path);
  if (image.channels != 1 && image.channels != 3)
    throw std::runtime_error("save_image: " + path + ": images have 1 or 3 channels, got " +
                             std::to_string(image.channels));
  if (image.data.size() != static_cast<size_t>(image.width) * image.height * image.channels)
    throw std::runtime_error("save_image: " + path + ": data size does not match its shape");
  const std::filesystem::path target(path);
  const std::string ext = target.extension().string();
  if (ext.empty()) throw std::runtime_error("save_image: " + path + " has no file extension");

  cv::Mat m(image.height, image.width, image.channels == 3 ? CV_8UC3 : CV_8UC1);
  for (int y = 0; y < image.height; ++y) {
    const uint8_t* src = image.pixel(0, y);
    uint8_t* dst = m.ptr<uint8_t>(y);
    if (image.channels == 3) {
      for (int x = 0; x < image.width; ++x) {  // RGB -> BGR
        dst[3 * x + 0] = src[3 * x + 2];
        dst[3 * x + 1] = src[3 * x + 1];
        dst[3 * x + 2] = src[3 * x + 0];
      }
    } else {
      std::copy(src, src + image.width, dst);
    }
  }
  std::vector<uint8_t> encoded;
  try {
    if (!cv::imencode(ext, m, encoded))
      throw std::runtime_error("save_image: cannot encode " + path);
  } catch (const cv::Exception& e) {
    throw std::runtime_error("save_image: cannot encode " + path + " (extension " + ext +
                             "): " + e.what());
  }
  // Temporary file beside the target, then rename: readers never see a partial file.
  std::filesystem::path tmp = target;
  tmp += ".tmp" + std::to_string(::getpid());
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) throw std::runtime_error("save_image: cannot open " + tmp.string() + " for writing");
    f.write(reinterpret_cast<const char*>(encoded.data()),
            static_cast<std::streamsize>(encoded.size()));
    if (!f) throw std::runtime_error("save_image: write failed for " + tmp.string());
  }
  std::error_code ec;
  std::filesystem::rename(tmp, target, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    throw std::runtime_error("save_image: cannot rename into " + path);
  }
}

}  // namespace cullnet::render
