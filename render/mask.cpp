#include "render/mask.h"

#include <algorithm>
#include <cstring>

namespace cullnet::render {

PixelBox intersect(const PixelBox& a, const PixelBox& b) {
  PixelBox r{std::max(a.x0, b.x0), std::max(a.y0, b.y0), std::min(a.x1, b.x1),
             std::min(a.y1, b.y1)};
  if (r.empty()) return PixelBox{};
  return r;
}

void Mask::reset(const PixelBox& w) {
  window = w.empty() ? PixelBox{} : w;
  const size_t n = static_cast<size_t>(window.width()) * window.height();
  data.resize(n);
  if (n) std::memset(data.data(), 0, n);
  bbox = PixelBox{};
}

int64_t Mask::count() const {
  int64_t n = 0;
  for (uint8_t v : data) n += v != 0;
  return n;
}

PixelBox tight_bbox(const Mask& mask) {
  const int w = mask.window.width(), h = mask.window.height();
  int x0 = w, y0 = h, x1 = -1, y1 = -1;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      if (mask.data[static_cast<size_t>(y) * w + x]) {
        x0 = std::min(x0, x);
        x1 = std::max(x1, x);
        y0 = std::min(y0, y);
        y1 = std::max(y1, y);
      }
  if (x1 < 0) return PixelBox{};
  return {mask.window.x0 + x0, mask.window.y0 + y0, mask.window.x0 + x1 + 1,
          mask.window.y0 + y1 + 1};
}

}  // namespace cullnet::render
