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
  return p;
}

ImageTransform jitter_transform(int width, int height, const AugmentParams& p) {
  // Scale about the image centre c, then shift: u' = s (u - c) + c + shift.
  const double cx = 0.5 * (width - 1), cy = 0.5 * (height - 1);
  return {p.scale, p.scale, cx - p.scale * cx + p.shift_x, cy - p.scale * cy + p.shift_y};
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
  } else {
    out_mask = render::Image();
  }
  if (p.dhue != 0 || p.sat != 1 || p.exposure != 1) color_jitter(out, p.dhue, p.sat, p.exposure);
  return T;
}

}  // namespace cullnet::data
