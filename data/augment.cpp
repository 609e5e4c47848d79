#include "data/augment.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace cullnet::data {

Eigen::Matrix2Xd ImageTransform::apply(const Eigen::Matrix2Xd& uv) const {
  Eigen::Matrix2Xd out(2, uv.cols());
  out.row(0) = (sx * uv.row(0).array() + bx).matrix();
  out.row(1) = (sy * uv.row(1).array() + by).matrix();
  return out;
}

ImageTransform compose(const ImageTransform& second, const ImageTransform& first) {
  return {second.sx * first.sx, second.sy * first.sy, second.sx * first.bx + second.bx,
          second.sy * first.by + second.by};
}

ImageTransform resize_transform(int src_w, int src_h, int dst_w, int dst_h) {
  // dst = (src + 0.5) * dst_size / src_size - 0.5
  const double sx = static_cast<double>(dst_w) / src_w, sy = static_cast<double>(dst_h) / src_h;
  return {sx, sy, 0.5 * sx - 0.5, 0.5 * sy - 0.5};
}

AugmentParams sample_augment(int width, int height, const AugmentOptions& opt, Rng& rng) {
  AugmentParams p;
  p.scale = rng.uniform(1 - opt.jitter, 1 + opt.jitter);
  p.shift_x = rng.uniform(-opt.jitter, opt.jitter) * width;
  p.shift_y = rng.uniform(-opt.jitter, opt.jitter) * height;
  p.dhue = rng.uniform(-opt.hue, opt.hue);
  p.sat = rng.scale_factor(opt.saturation);
  p.exposure = rng.scale_factor(opt.exposure);
  p.replace_background = rng.coin(opt.background_probability);
  p.occlude = rng.coin(opt.occlusion_probability);
  return p;
}

ImageTransform jitter_transform(int width, int height, const AugmentParams& p) {
  // Scale about the image centre c, then shift: u' = s (u - c) + c + shift.
  const double cx = 0.5 * (width - 1), cy = 0.5 * (height - 1);
  return {p.scale, p.scale, cx - p.scale * cx + p.shift_x, cy - p.scale * cy + p.shift_y};
}

bool zoom_view(int width, int height, const Eigen::Vector2d& box_lo, const Eigen::Vector2d& box_hi,
               const AugmentOptions& opt, Rng& rng, AugmentParams& p) {
  const double W = width, H = height;
  const double share = std::max((box_hi.x() - box_lo.x()) / W, (box_hi.y() - box_lo.y()) / H);
  const double f = rng.uniform(opt.zoom_fill_min, opt.zoom_fill_max);
  const double side = share / f;  // the window's side over the image's
  if (!(side < 1) || !(share > 0)) return false;
  const double s = 1 / std::max(side, 1 / opt.zoom_max);
  // u' = s (u - c) + c + shift takes the box centre m to c + o: shift = o - s (m - c).
  const double cx = 0.5 * (W - 1), cy = 0.5 * (H - 1);
  const Eigen::Vector2d m = 0.5 * (box_lo + box_hi);
  const double ox = rng.uniform(-opt.zoom_offset, opt.zoom_offset) * W;
  const double oy = rng.uniform(-opt.zoom_offset, opt.zoom_offset) * H;
  p.scale = s;
  p.shift_x = ox - s * (m.x() - cx);
  p.shift_y = oy - s * (m.y() - cy);
  return true;
}

void color_jitter(render::Image& image, double dhue, double sat, double exposure) {
  if (image.channels != 3) throw std::invalid_argument("color_jitter: needs an RGB image");
  const float dh = static_cast<float>(dhue) * 6.0f;  // hue in sixths of the circle
  const float fs = static_cast<float>(sat), fv = static_cast<float>(exposure);
  const size_t n = static_cast<size_t>(image.width) * image.height;
  uint8_t* px = image.data.data();
  for (size_t i = 0; i < n; ++i, px += 3) {
    // RGB -> HSV (h in [0, 6), s, v in [0, 1]).
    const float r = px[0] / 255.0f, g = px[1] / 255.0f, b = px[2] / 255.0f;
    const float mx = std::max({r, g, b}), mn = std::min({r, g, b}), d = mx - mn;
    float h = 0;
    if (d > 0) {
      if (mx == r)
        h = std::fmod((g - b) / d + 6.0f, 6.0f);
      else if (mx == g)
        h = (b - r) / d + 2.0f;
      else
        h = (r - g) / d + 4.0f;
    }
    float s = mx > 0 ? d / mx : 0.0f, v = mx;
    h += dh;
    h -= 6.0f * std::floor(h / 6.0f);
    s = std::min(1.0f, s * fs);
    v = std::min(1.0f, v * fv);
    // HSV -> RGB.
    const float c = v * s, x = c * (1 - std::fabs(std::fmod(h, 2.0f) - 1)), m = v - c;
    float rr, gg, bb;
    switch (std::min(5, static_cast<int>(h))) {
      case 0:
        rr = c, gg = x, bb = 0;
        break;
      case 1:
        rr = x, gg = c, bb = 0;
        break;
      case 2:
        rr = 0, gg = c, bb = x;
        break;
      case 3:
        rr = 0, gg = x, bb = c;
        break;
      case 4:
        rr = x, gg = 0, bb = c;
        break;
      default:
        rr = c, gg = 0, bb = x;
        break;
    }
    px[0] = static_cast<uint8_t>(std::clamp((rr + m) * 255.0f + 0.5f, 0.0f, 255.0f));
    px[1] = static_cast<uint8_t>(std::clamp((gg + m) * 255.0f + 0.5f, 0.0f, 255.0f));
    px[2] = static_cast<uint8_t>(std::clamp((bb + m) * 255.0f + 0.5f, 0.0f, 255.0f));
  }
}

void replace_background(render::Image& image, const render::Image& mask,
                        const render::Image& background) {
  if (mask.channels != 1 || mask.width != image.width || mask.height != image.height ||
      background.width != image.width || background.height != image.height ||
      background.channels != image.channels)
    throw std::invalid_argument("replace_background: image, mask and background sizes differ");
  const size_t n = static_cast<size_t>(image.width) * image.height;
  const int C = image.channels;
  for (size_t i = 0; i < n; ++i)
    if (mask.data[i] == 0)
      for (int c = 0; c < C; ++c) image.data[i * C + c] = background.data[i * C + c];
}

namespace {

// Even-odd rule for a closed polygon (xs, ys).
bool inside_polygon(const double* xs, const double* ys, int n, double x, double y) {
  bool in = false;
  for (int i = 0, j = n - 1; i < n; j = i++)
    if ((ys[i] > y) != (ys[j] > y) && x < xs[j] + (y - ys[j]) * (xs[i] - xs[j]) / (ys[i] - ys[j]))
      in = !in;
  return in;
}

}  // namespace

void paste_occluders(render::Image& image, const render::Image& mask, const AugmentOptions& opt,
                     const BackgroundSource* backgrounds, Rng& rng) {
  if (mask.width != image.width || mask.height != image.height || mask.channels != 1 ||
      image.channels != 3)
    throw std::invalid_argument("paste_occluders: needs an RGB image and a mask of its size");
  if (!(opt.occlusion_min >= 0 && opt.occlusion_min <= opt.occlusion_max) ||
      !std::isfinite(opt.occlusion_max) || opt.occluders_max < 1)
    throw std::invalid_argument(
        "paste_occluders: need 0 <= occlusion_min <= occlusion_max and occluders_max >= 1");
  int x0 = image.width, y0 = image.height, x1 = -1, y1 = -1;
  for (int y = 0; y < mask.height; ++y)
    for (int x = 0; x < mask.width; ++x)
      if (mask.data[static_cast<size_t>(y) * mask.width + x]) {
        x0 = std::min(x0, x), x1 = std::max(x1, x);
        y0 = std::min(y0, y), y1 = std::max(y1, y);
      }
  if (x1 < 0) return;
  const double bw = x1 - x0 + 1, bh = y1 - y0 + 1;
  const int n = 1 + static_cast<int>(rng.below(static_cast<uint64_t>(opt.occluders_max)));
  for (int k = 0; k < n; ++k) {
    const double area = rng.uniform(opt.occlusion_min, opt.occlusion_max) * bw * bh;
    const double aspect = std::exp(rng.uniform(-0.5, 0.5));
    // Semi-axes of an ellipse of that area; the polygon's vertices lie at 0.6..1.2 of them,
    // which gives it about the same area.
    const double rx = std::sqrt(area / M_PI * aspect), ry = std::sqrt(area / M_PI / aspect);
    const double cx = rng.uniform(x0, x1 + 1), cy = rng.uniform(y0, y1 + 1);
    const bool ellipse = rng.coin();
    constexpr int kMaxVertices = 10;
    double px[kMaxVertices], py[kMaxVertices];
    const int m = 5 + static_cast<int>(rng.below(kMaxVertices - 4));  // 5..10 vertices
    const double turn = rng.uniform(0, 2 * M_PI);
    for (int i = 0; i < m; ++i) {
      const double a = turn + 2 * M_PI * (i + rng.uniform(-0.3, 0.3)) / m;
      const double r = rng.uniform(0.6, 1.2);
      px[i] = cx + r * rx * std::cos(a);
      py[i] = cy + r * ry * std::sin(a);
    }
    const double ex = ellipse ? rx : 1.2 * rx, ey = ellipse ? ry : 1.2 * ry;  // extent
    const int ox0 = std::max(0, static_cast<int>(std::floor(cx - ex))),
              ox1 = std::min(image.width - 1, static_cast<int>(std::ceil(cx + ex)));
    const int oy0 = std::max(0, static_cast<int>(std::floor(cy - ey))),
              oy1 = std::min(image.height - 1, static_cast<int>(std::ceil(cy + ey)));
    if (ox1 < ox0 || oy1 < oy0) continue;
    const int fw = ox1 - ox0 + 1, fh = oy1 - oy0 + 1;
    const render::Image fill =
        backgrounds ? backgrounds->sample(fw, fh, rng)
                    : procedural_background(fw, fh, static_cast<ProceduralKind>(rng.below(3)), rng);
    for (int y = oy0; y <= oy1; ++y)
      for (int x = ox0; x <= ox1; ++x) {
        bool in;
        if (ellipse) {
          const double dx = (x - cx) / rx, dy = (y - cy) / ry;
          in = dx * dx + dy * dy <= 1;
        } else {
          in = inside_polygon(px, py, m, x, y);
        }
        if (in) std::copy_n(fill.pixel(x - ox0, y - oy0), 3, image.pixel(x, y));
      }
  }
}

ImageTransform augment(const render::Image& image, const render::Image& mask, int out_w, int out_h,
                       const AugmentParams& p, const AugmentOptions& opt,
                       const BackgroundSource* backgrounds, Rng& rng, render::Image& out,
                       render::Image& out_mask) {
  const ImageTransform T = compose(resize_transform(image.width, image.height, out_w, out_h),
                                   jitter_transform(image.width, image.height, p));
  if (out.width != out_w || out.height != out_h || out.channels != image.channels)
    out = render::Image(out_w, out_h, image.channels);
  resample(image, T.inverse_x(), T.inverse_y(), Interp::kBilinear, opt.fill, out);
  if (!mask.empty()) {
    if (mask.width != image.width || mask.height != image.height || mask.channels != 1)
      throw std::invalid_argument("augment: mask size differs from the image");
    if (out_mask.width != out_w || out_mask.height != out_h || out_mask.channels != 1)
      out_mask = render::Image(out_w, out_h, 1);
    resample(mask, T.inverse_x(), T.inverse_y(), Interp::kNearest, nullptr, out_mask);
    if (p.replace_background && backgrounds)
      replace_background(out, out_mask, backgrounds->sample(out_w, out_h, rng));
    if (p.occlude) paste_occluders(out, out_mask, opt, backgrounds, rng);
  } else {
    out_mask = render::Image();
  }
  if (p.dhue != 0 || p.sat != 1 || p.exposure != 1) color_jitter(out, p.dhue, p.sat, p.exposure);
  return T;
}

}  // namespace cullnet::data
