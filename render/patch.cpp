#include "render/patch.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

namespace cullnet::render {

const char* to_string(PatchStatus s) {
  switch (s) {
    case PatchStatus::kOk:
      return "ok";
    case PatchStatus::kEmptyMask:
      return "empty mask";
    case PatchStatus::kOffImage:
      return "off image";
  }
  return "?";
}

PatchExtractor::PatchExtractor(const PatchOptions& options)
    : options_(options), rasterizer_(options.z_near) {
  if (options_.size < 1 || options_.size > 4096)
    throw std::invalid_argument("PatchExtractor: size must be in [1, 4096], got " +
                                std::to_string(options_.size));
  if (!(options_.padding >= 0) || options_.padding > 10)
    throw std::invalid_argument("PatchExtractor: padding must be in [0, 10], got " +
                                std::to_string(options_.padding));
  for (int c = 0; c < 3; ++c) {
    if (!(options_.stddev[c] > 0))
      throw std::invalid_argument("PatchExtractor: stddev must be > 0");
    for (int v = 0; v < 256; ++v)
      norm_[c][v] = (v / 255.0f - options_.mean[c]) / options_.stddev[c];
  }
}

void PatchExtractor::make_taps(double lo, double hi, int extent, std::vector<Tap>& taps) const {
  const int S = options_.size;
  taps.resize(static_cast<size_t>(S));
  const double step = (hi - lo) / S;
  for (int j = 0; j < S; ++j) {
    const double s = lo + (j + 0.5) * step - 0.5;  // sample position, pixel-centre coords
    const double f = std::floor(s);
    const int i0 = static_cast<int>(f);
    const float w1 = static_cast<float>(s - f);
    Tap& t = taps[j];
    t.i0 = i0 >= 0 && i0 < extent ? i0 : -1;
    t.i1 = i0 + 1 >= 0 && i0 + 1 < extent ? i0 + 1 : -1;
    t.w0 = 1.0f - w1;
    t.w1 = w1;
    t.nearest = static_cast<int>(std::floor(s + 0.5));
  }
}

PatchInfo PatchExtractor::make_patch(const Image& rgb, const Mask& mask, float* out,
                                     const CropJitter& jitter) {
  if (!(jitter.scale > 0) || !std::isfinite(jitter.scale) || !std::isfinite(jitter.shift_x) ||
      !std::isfinite(jitter.shift_y))
    throw std::invalid_argument("PatchExtractor: crop jitter needs a finite scale > 0 and shifts");
  const int S = options_.size;
  const size_t plane = static_cast<size_t>(S) * S;
  PatchInfo info;
  info.mask_box = mask.bbox;
  if (mask.bbox.empty()) {
    info.status = PatchStatus::kEmptyMask;
  } else if (intersect(mask.bbox, PixelBox::of_size(rgb.width, rgb.height)).empty()) {
    info.status = PatchStatus::kOffImage;
  } else {
    info.status = PatchStatus::kOk;
  }
  if (info.status != PatchStatus::kOk) {
    std::memset(out, 0, 4 * plane * sizeof(float));
    return info;
  }
  const double pw = options_.padding * mask.bbox.width();
  const double ph = options_.padding * mask.bbox.height();
  info.crop_x0 = mask.bbox.x0 - pw;
  info.crop_x1 = mask.bbox.x1 + pw;
  info.crop_y0 = mask.bbox.y0 - ph;
  info.crop_y1 = mask.bbox.y1 + ph;
  if (jitter.scale != 1 || jitter.shift_x != 0 || jitter.shift_y != 0) {
    const double w = info.crop_x1 - info.crop_x0, h = info.crop_y1 - info.crop_y0;
    const double cx = 0.5 * (info.crop_x0 + info.crop_x1) + jitter.shift_x * w;
    const double cy = 0.5 * (info.crop_y0 + info.crop_y1) + jitter.shift_y * h;
    info.crop_x0 = cx - 0.5 * jitter.scale * w;
    info.crop_x1 = cx + 0.5 * jitter.scale * w;
    info.crop_y0 = cy - 0.5 * jitter.scale * h;
    info.crop_y1 = cy + 0.5 * jitter.scale * h;
  }
  make_taps(info.crop_x0, info.crop_x1, rgb.width, xtaps_);
  make_taps(info.crop_y0, info.crop_y1, rgb.height, ytaps_);

  float* out_c[3] = {out, out + plane, out + 2 * plane};
  float* out_m = out + 3 * plane;
  for (int i = 0; i < S; ++i) {
    const Tap& ty = ytaps_[i];
    const uint8_t* row0 = ty.i0 >= 0 ? rgb.pixel(0, ty.i0) : nullptr;
    const uint8_t* row1 = ty.i1 >= 0 ? rgb.pixel(0, ty.i1) : nullptr;
    for (int j = 0; j < S; ++j) {
      const Tap& tx = xtaps_[j];
      // Bilinear over the four taps; a tap outside the image contributes 0 (the mean).
      for (int c = 0; c < 3; ++c) {
        const auto& n = norm_[c];
        float v = 0;
        if (row0) {
          if (tx.i0 >= 0) v += ty.w0 * tx.w0 * n[row0[3 * tx.i0 + c]];
          if (tx.i1 >= 0) v += ty.w0 * tx.w1 * n[row0[3 * tx.i1 + c]];
        }
        if (row1) {
          if (tx.i0 >= 0) v += ty.w1 * tx.w0 * n[row1[3 * tx.i0 + c]];
          if (tx.i1 >= 0) v += ty.w1 * tx.w1 * n[row1[3 * tx.i1 + c]];
        }
        out_c[c][static_cast<size_t>(i) * S + j] = v;
      }
      out_m[static_cast<size_t>(i) * S + j] = mask.at(tx.nearest, ty.nearest) ? 1.0f : 0.0f;
    }
  }
  return info;
}

void PatchExtractor::extract(const Image& rgb, const pose::Mesh& mesh, const pose::Intrinsics& K,
                             const std::vector<pose::Pose>& poses, nn::Tensor& batch,
                             std::vector<PatchInfo>& info) {
  if (rgb.channels != 3 || rgb.width <= 0 || rgb.height <= 0 ||
      rgb.data.size() != static_cast<size_t>(rgb.width) * rgb.height * 3)
    throw std::invalid_argument("PatchExtractor: need a non-empty RGB image, got " +
                                std::to_string(rgb.width) + " x " + std::to_string(rgb.height) +
                                " x " + std::to_string(rgb.channels));
  const int64_t k = static_cast<int64_t>(poses.size());
  const int S = options_.size;
  batch.resize(nn::Shape{k, 4, S, S});
  info.resize(poses.size());
  // Masks are rendered up to one image size beyond each edge, so that crops leaving
  // the image keep their true box and mask.
  const PixelBox limit{-rgb.width, -rgb.height, 2 * rgb.width, 2 * rgb.height};
  for (int64_t n = 0; n < k; ++n) {
    rasterizer_.rasterize_footprint(mesh, K, poses[n], limit, mask_);
    info[n] = make_patch(rgb, mask_, batch.data() + n * 4 * S * S);
  }
}

}  // namespace cullnet::render
