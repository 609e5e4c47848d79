#include "data/background.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>

#include "data/dataset.h"
#include "data/resample.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;

void random_colour(Rng& rng, uint8_t out[3]) {
  for (int c = 0; c < 3; ++c) out[c] = static_cast<uint8_t>(rng.below(256));
}

// Value noise: random colours on a coarse grid, bilinearly upsampled, plus fine grain.
render::Image noise(int w, int h, Rng& rng) {
  const int cell = 8 + static_cast<int>(rng.below(57));  // 8..64 px
  const int gw = std::max(2, w / cell + 2), gh = std::max(2, h / cell + 2);
  render::Image grid(gw, gh, 3);
  for (auto& v : grid.data) v = static_cast<uint8_t>(rng.below(256));
  render::Image out = resize_bilinear(grid, w, h);
  const int grain = static_cast<int>(rng.below(24));
  if (grain > 0) {
    for (auto& v : out.data) {
      const int d = static_cast<int>(rng.below(2 * grain + 1)) - grain;
      v = static_cast<uint8_t>(std::clamp(v + d, 0, 255));
    }
  }
  return out;
}

render::Image gradient(int w, int h, Rng& rng) {
  uint8_t a[3], b[3];
  random_colour(rng, a);
  random_colour(rng, b);
  const double angle = rng.uniform(0, 2 * M_PI);
  const double dx = std::cos(angle), dy = std::sin(angle);
  // Projections of the corners onto the direction give the range mapped to [0, 1].
  const double p[4] = {0, dx * (w - 1), dy * (h - 1), dx * (w - 1) + dy * (h - 1)};
  const double lo = *std::min_element(p, p + 4), hi = *std::max_element(p, p + 4);
  render::Image out(w, h, 3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double t = hi > lo ? (dx * x + dy * y - lo) / (hi - lo) : 0.0;
      uint8_t* px = out.pixel(x, y);
      for (int c = 0; c < 3; ++c)
        px[c] = static_cast<uint8_t>(std::lround(a[c] + t * (b[c] - a[c])));
    }
  return out;
}

// A random base colour under 10..40 filled axis-aligned rectangles and ellipses.
render::Image shapes(int w, int h, Rng& rng) {
  uint8_t base[3];
  random_colour(rng, base);
  render::Image out(w, h, 3);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) std::copy(base, base + 3, out.pixel(x, y));
  const int n = 10 + static_cast<int>(rng.below(31));
  for (int k = 0; k < n; ++k) {
    uint8_t col[3];
    random_colour(rng, col);
    const double cx = rng.uniform(0, w), cy = rng.uniform(0, h);
    const double rx = rng.uniform(0.02, 0.25) * w, ry = rng.uniform(0.02, 0.25) * h;
    const bool ellipse = rng.coin();
    const int x0 = std::max(0, static_cast<int>(cx - rx)),
              x1 = std::min(w - 1, static_cast<int>(cx + rx));
    const int y0 = std::max(0, static_cast<int>(cy - ry)),
              y1 = std::min(h - 1, static_cast<int>(cy + ry));
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        if (ellipse) {
          const double ex = (x - cx) / rx, ey = (y - cy) / ry;
          if (ex * ex + ey * ey > 1) continue;
        }
        std::copy(col, col + 3, out.pixel(x, y));
      }
  }
  return out;
}

bool is_image_file(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext == ".jpg" || ext == ".jpeg" || ext == ".png";
}

}  // namespace

render::Image procedural_background(int width, int height, ProceduralKind kind, Rng& rng) {
  if (width <= 0 || height <= 0) throw std::invalid_argument("procedural_background: bad size");
  switch (kind) {
    case ProceduralKind::kNoise:
      return noise(width, height, rng);
    case ProceduralKind::kGradient:
      return gradient(width, height, rng);
    case ProceduralKind::kShapes:
      return shapes(width, height, rng);
  }
  throw std::invalid_argument("procedural_background: unknown kind");
}

BackgroundSource::BackgroundSource(const std::string& folder) {
  if (folder.empty()) return;
  if (!fs::is_directory(folder)) throw DataError(folder + ": background folder does not exist");
  for (const auto& e : fs::directory_iterator(folder))
    if (e.is_regular_file() && is_image_file(e.path())) files_.push_back(e.path().string());
  std::sort(files_.begin(), files_.end());
  if (files_.empty()) throw DataError(folder + ": no .jpg/.jpeg/.png files in background folder");
}

render::Image BackgroundSource::sample(int width, int height, Rng& rng) const {
  if (files_.empty())
    return procedural_background(width, height, static_cast<ProceduralKind>(rng.below(3)), rng);
  const render::Image im = render::load_image(files_[rng.below(files_.size())]);
  // Random crop of at least half of each side, resized to the requested size.
  const double cw = rng.uniform(0.5, 1.0) * im.width, ch = rng.uniform(0.5, 1.0) * im.height;
  const double x0 = rng.uniform(0, im.width - cw), y0 = rng.uniform(0, im.height - ch);
  render::Image out(width, height, 3);
  const double ax = cw / width, ay = ch / height;
  resample(im, {ax, x0 + 0.5 * ax - 0.5}, {ay, y0 + 0.5 * ay - 0.5}, Interp::kBilinear, nullptr,
           out);
  return out;
}

}  // namespace cullnet::data
