#include "data/background.h"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <stdexcept>
#include <thread>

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

// .webp too: Debian's OpenCV imgcodecs links libwebp (gnome-backgrounds ships WebP).
bool is_image_file(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext == ".jpg" || ext == ".jpeg" || ext == ".png" || ext == ".webp";
}

std::vector<std::string> split_folders(const std::string& folders) {
  std::vector<std::string> out;
  size_t start = 0;
  for (;;) {
    const size_t end = folders.find(':', start);
    const std::string f = folders.substr(start, end == std::string::npos ? end : end - start);
    if (!f.empty()) out.push_back(f);
    if (end == std::string::npos) return out;
    start = end + 1;
  }
}

// Area-average downscale so that the long side is at most max_side (each output pixel the
// mean of the source pixels its footprint covers, weighted by overlap): a plain bilinear
// resize of a 5K wallpaper would alias.
render::Image downscale(const render::Image& im, int max_side) {
  const int long_side = std::max(im.width, im.height);
  if (max_side <= 0 || long_side <= max_side) return im;
  const double f = static_cast<double>(max_side) / long_side;
  const int W = std::max(1, static_cast<int>(std::lround(im.width * f)));
  const int H = std::max(1, static_cast<int>(std::lround(im.height * f)));
  const double ax = static_cast<double>(im.width) / W, ay = static_cast<double>(im.height) / H;
  const int C = im.channels;
  // Horizontal pass into doubles (H_src, W, C), then vertical. Each output column's
  // footprint (source columns and weights) is computed once; the pass then walks the
  // source row by row (a 5K wallpaper read column by column missed the cache on every
  // pixel and made the first use of each background the loader's largest cost).
  struct Tap {
    int sx;
    double w;
  };
  std::vector<Tap> taps;
  std::vector<size_t> first_tap(static_cast<size_t>(W) + 1, 0);
  for (int x = 0; x < W; ++x) {
    const double s0 = x * ax, s1 = (x + 1) * ax;
    for (int sx = static_cast<int>(s0); sx < im.width && sx < s1; ++sx)
      taps.push_back({sx, (std::min<double>(sx + 1, s1) - std::max<double>(sx, s0)) / ax});
    first_tap[static_cast<size_t>(x) + 1] = taps.size();
  }
  std::vector<double> rows(static_cast<size_t>(im.height) * W * C, 0.0);
  for (int y = 0; y < im.height; ++y) {
    const uint8_t* src = &im.data[static_cast<size_t>(y) * im.width * C];
    double* r = &rows[static_cast<size_t>(y) * W * C];
    for (int x = 0; x < W; ++x, r += C)
      for (size_t t = first_tap[static_cast<size_t>(x)]; t < first_tap[static_cast<size_t>(x) + 1];
           ++t) {
        const uint8_t* p = src + static_cast<size_t>(taps[t].sx) * C;
        for (int c = 0; c < C; ++c) r[c] += taps[t].w * p[c];
      }
  }
  render::Image out(W, H, C);
  std::vector<double> acc(static_cast<size_t>(W) * C);
  for (int y = 0; y < H; ++y) {
    std::fill(acc.begin(), acc.end(), 0.0);
    const double s0 = y * ay, s1 = (y + 1) * ay;
    for (int sy = static_cast<int>(s0); sy < im.height && sy < s1; ++sy) {
      const double w = (std::min<double>(sy + 1, s1) - std::max<double>(sy, s0)) / ay;
      const double* r = &rows[static_cast<size_t>(sy) * W * C];
      for (size_t i = 0; i < acc.size(); ++i) acc[i] += w * r[i];
    }
    uint8_t* o = out.pixel(0, y);
    for (size_t i = 0; i < acc.size(); ++i)
      o[i] = static_cast<uint8_t>(std::clamp(std::lround(acc[i]), 0L, 255L));
  }
  return out;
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

BackgroundSource::BackgroundSource(const std::string& folders, BackgroundLimits limits)
    : limits_(limits) {
  if (folders.empty()) return;
  std::vector<std::string> found;
  for (const std::string& folder : split_folders(folders)) {
    if (!fs::is_directory(folder)) throw DataError(folder + ": background folder does not exist");
    // Directory links are not followed (no cycles); file links are, and deduplicated below.
    for (auto it = fs::recursive_directory_iterator(folder,
                                                    fs::directory_options::skip_permission_denied);
         it != fs::recursive_directory_iterator(); ++it) {
      std::error_code ec;
      if (it->is_regular_file(ec) && is_image_file(it->path()))
        found.push_back(it->path().string());
    }
  }
  std::sort(found.begin(), found.end());
  std::set<std::string> seen;  // canonical targets
  for (const std::string& f : found) {
    std::error_code ec;
    const fs::path target = fs::canonical(f, ec);
    if (!seen.insert(ec ? f : target.string()).second) continue;
    bool readable = false;
    try {
      readable = cv::haveImageReader(f);  // checks the file's signature, no decoding
    } catch (const cv::Exception&) {
    }
    if (!readable) {
      std::fprintf(stderr, "warning: background %s: not an image OpenCV can decode, skipped\n",
                   f.c_str());
      continue;
    }
    files_.push_back(f);
  }
  if (files_.empty())
    throw DataError(folders +
                    ": no decodable .jpg/.jpeg/.png/.webp files in the background folder");
  cache_.assign(files_.size(), nullptr);
  bad_.assign(files_.size(), 0);
}

std::shared_ptr<const render::Image> BackgroundSource::image(size_t i) const {
  if (i >= files_.size()) throw std::out_of_range("BackgroundSource::image: no such file");
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (bad_[i]) return nullptr;
    if (cache_[i]) return cache_[i];
  }
  // Decoded outside the lock: two threads may decode the same file once each, harmlessly.
  std::shared_ptr<const render::Image> im;
  std::string error;
  try {
    im = std::make_shared<const render::Image>(
        downscale(render::load_image(files_[i]), limits_.max_side));
  } catch (const std::exception& e) {
    error = e.what();
  }
  std::lock_guard<std::mutex> lock(mu_);
  if (!im) {
    if (!bad_[i])
      std::fprintf(stderr, "warning: background %s does not decode, skipped: %s\n",
                   files_[i].c_str(), error.c_str());
    bad_[i] = 1;
    return nullptr;
  }
  if (cache_[i]) return cache_[i];
  if (cached_bytes_ + im->data.size() <= limits_.cache_bytes) {
    cache_[i] = im;
    cached_bytes_ += im->data.size();
  }
  return im;
}

void BackgroundSource::preload(int threads) const {
  std::atomic<size_t> next{0};
  auto work = [&]() {
    for (size_t i = next++; i < files_.size(); i = next++) image(i);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (std::thread& t : pool) t.join();
}

render::Image BackgroundSource::sample(int width, int height, Rng& rng) const {
  if (files_.empty())
    return procedural_background(width, height, static_cast<ProceduralKind>(rng.below(3)), rng);
  const size_t first = rng.below(files_.size());
  std::shared_ptr<const render::Image> picked;
  for (size_t k = 0; k < files_.size() && !picked; ++k) picked = image((first + k) % files_.size());
  if (!picked)
    throw DataError("background: none of the " + std::to_string(files_.size()) +
                    " background files decodes");
  const render::Image& im = *picked;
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
