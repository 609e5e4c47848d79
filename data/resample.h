// Axis-aligned resampling of 8-bit images: the one geometric operation the data pipeline
// needs. Resizing, and the paper's random scale + translation augmentation, are both maps
// of the form  src = a * dst + b  per axis (pixel (0, 0) is the centre of the top-left
// pixel), so one resampler serves both and they compose into a single pass.
//
// Sampling: a destination pixel whose source point lies within the source image grown by
// half a pixel is interpolated (taps clamped to the edge); one farther out gets `fill`.
#pragma once

#include <cstdint>

#include "render/image.h"

namespace cullnet::data {

enum class Interp { kBilinear, kNearest };

// src coordinate = a * dst coordinate + b, for one axis.
struct AxisMap {
  double a = 1, b = 0;
};

// Resamples `src` into `dst`, which must already have its size and src's channel count
// (its buffer is reused). fill: one value per channel, or nullptr for zeros.
// Uses the table-driven fast path unless set_resample_fast_path(false).
void resample(const render::Image& src, const AxisMap& mx, const AxisMap& my, Interp interp,
              const uint8_t* fill, render::Image& dst);
// The plain per-pixel version the fast path is tested against.
void resample_reference(const render::Image& src, const AxisMap& mx, const AxisMap& my,
                        Interp interp, const uint8_t* fill, render::Image& dst);

// Runtime switch for the fast path (default on); process-wide.
void set_resample_fast_path(bool enabled);
bool resample_fast_path();

// Bilinear resize to (width, height) with pixel centres aligned (OpenCV's INTER_LINEAR
// geometry): src = (dst + 0.5) * src_size / dst_size - 0.5.
render::Image resize_bilinear(const render::Image& src, int width, int height);

}  // namespace cullnet::data
