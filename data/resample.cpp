#include "data/resample.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace cullnet::data {
namespace {

std::atomic<bool> g_fast{true};

void check(const render::Image& src, const render::Image& dst) {
  if (src.empty() || dst.empty() || src.channels != dst.channels || src.channels > 4)
    throw std::invalid_argument(
        "resample: source and destination must be non-empty with the "
        "same channel count (at most 4)");
}

// Taps of one destination coordinate: i0, i1 source indices, w weight of i1, or outside.
struct Tap {
  int i0 = 0, i1 = 0;
  float w = 0;
  bool inside = false;
};

Tap tap(double a, double b, int d, int n, Interp interp) {
  Tap t;
  const double s = a * d + b;
  t.inside = s >= -0.5 && s <= n - 0.5;
  if (!t.inside) return t;
  if (interp == Interp::kNearest) {
    t.i0 = t.i1 = std::clamp(static_cast<int>(std::floor(s + 0.5)), 0, n - 1);
    return t;
  }
  const double f = std::floor(s);
  t.w = static_cast<float>(s - f);
  t.i0 = std::clamp(static_cast<int>(f), 0, n - 1);
  t.i1 = std::clamp(static_cast<int>(f) + 1, 0, n - 1);
  return t;
}

inline uint8_t to_u8(float v) {
  return static_cast<uint8_t>(std::clamp(v + 0.5f, 0.0f, 255.0f));
}

}  // namespace

void set_resample_fast_path(bool enabled) {
  g_fast = enabled;
}
bool resample_fast_path() {
  return g_fast;
}

void resample_reference(const render::Image& src, const AxisMap& mx, const AxisMap& my,
                        Interp interp, const uint8_t* fill, render::Image& dst) {
  check(src, dst);
  const int C = src.channels;
  for (int y = 0; y < dst.height; ++y) {
    const Tap ty = tap(my.a, my.b, y, src.height, interp);
    for (int x = 0; x < dst.width; ++x) {
      const Tap tx = tap(mx.a, mx.b, x, src.width, interp);
      uint8_t* out = dst.pixel(x, y);
      for (int c = 0; c < C; ++c) {
        if (!tx.inside || !ty.inside) {
          out[c] = fill ? fill[c] : 0;
          continue;
        }
        // Two horizontal lerps, then one vertical (same order as the fast path).
        const float p00 = src.pixel(tx.i0, ty.i0)[c], p01 = src.pixel(tx.i1, ty.i0)[c];
        const float p10 = src.pixel(tx.i0, ty.i1)[c], p11 = src.pixel(tx.i1, ty.i1)[c];
        const float top = p00 + tx.w * (p01 - p00), bot = p10 + tx.w * (p11 - p10);
        out[c] = to_u8(top + ty.w * (bot - top));
      }
    }
  }
}

void resample(const render::Image& src, const AxisMap& mx, const AxisMap& my, Interp interp,
              const uint8_t* fill, render::Image& dst) {
  if (!g_fast) return resample_reference(src, mx, my, interp, fill, dst);
  check(src, dst);
  const int C = src.channels, W = dst.width;
  // Per-thread tables reused across calls (the loader calls this per image).
  thread_local std::vector<Tap> xs;
  thread_local std::vector<float> top, bot;
  xs.resize(W);
  for (int x = 0; x < W; ++x) xs[x] = tap(mx.a, mx.b, x, src.width, interp);
  top.resize(static_cast<size_t>(W) * C);
  bot.resize(static_cast<size_t>(W) * C);
  uint8_t zero[4] = {0, 0, 0, 0};
  const uint8_t* f = fill ? fill : zero;

  for (int y = 0; y < dst.height; ++y) {
    const Tap ty = tap(my.a, my.b, y, src.height, interp);
    uint8_t* out = dst.pixel(0, y);
    if (!ty.inside) {
      for (int x = 0; x < W; ++x)
        for (int c = 0; c < C; ++c) out[x * C + c] = f[c];
      continue;
    }
    const uint8_t* r0 = src.pixel(0, ty.i0);
    const uint8_t* r1 = src.pixel(0, ty.i1);
    // Horizontal pass over both source rows, then a vertical lerp per pixel.
    for (int x = 0; x < W; ++x) {
      const Tap& tx = xs[x];
      const uint8_t* a0 = r0 + tx.i0 * C;
      const uint8_t* a1 = r0 + tx.i1 * C;
      const uint8_t* b0 = r1 + tx.i0 * C;
      const uint8_t* b1 = r1 + tx.i1 * C;
      for (int c = 0; c < C; ++c) {
        const float p00 = a0[c], p01 = a1[c], p10 = b0[c], p11 = b1[c];
        top[x * C + c] = p00 + tx.w * (p01 - p00);
        bot[x * C + c] = p10 + tx.w * (p11 - p10);
      }
    }
    const float wy = ty.w;
    for (int x = 0; x < W; ++x) {
      if (!xs[x].inside) {
        for (int c = 0; c < C; ++c) out[x * C + c] = f[c];
        continue;
      }
      for (int c = 0; c < C; ++c) {
        const float t = top[x * C + c], b = bot[x * C + c];
        out[x * C + c] = to_u8(t + wy * (b - t));
      }
    }
  }
}

render::Image resize_bilinear(const render::Image& src, int width, int height) {
  if (width <= 0 || height <= 0) throw std::invalid_argument("resize_bilinear: bad size");
  render::Image dst(width, height, src.channels);
  const double ax = static_cast<double>(src.width) / width;
  const double ay = static_cast<double>(src.height) / height;
  resample(src, {ax, 0.5 * ax - 0.5}, {ay, 0.5 * ay - 0.5}, Interp::kBilinear, nullptr, dst);
  return dst;
}

}  // namespace cullnet::data
