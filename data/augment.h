// Training-time augmentation as in the paper (after single-shot pose / YOLO):
//  - hue shifted by up to +-hue of the colour circle, saturation and exposure (HSV value)
//    multiplied by a factor in [1, 1.5] or its reciprocal (YOLO's rand_scale);
//  - random scale and translation by up to 20 % of the image size. This is a change of
//    the intrinsics, not of the pose: a pixel u maps to u' = s u + b, so
//    fx' = s fx, cx' = s cx + b (same for y) and every keypoint projects to u' (the pose
//    is unchanged; keypoints and K stay consistent);
//  - the background of a training image replaced using its object mask (the paper pastes
//    SUN397 / PASCAL VOC images; here any photo folder, data/background.h);
//  - not in the paper: occluders pasted over part of the object (random ellipses and
//    star-shaped polygons filled with a crop of a background photo or a procedural
//    texture), because the real test images (LM-O) show objects partly hidden by others
//    while the renders never do. The keypoint targets stay those of the whole object: it
//    is still there, behind the occluder, and the network is asked to find it as in LM-O.
// Everything is deterministic for the Rng's state.
#pragma once

#include <Eigen/Core>

#include "data/background.h"
#include "data/random.h"
#include "data/resample.h"
#include "pose/camera.h"
#include "render/image.h"

namespace cullnet::data {

// Per-axis affine pixel map dst = s * src + b (pixel centres at integers).
struct ImageTransform {
  double sx = 1, sy = 1, bx = 0, by = 0;

  Eigen::Vector2d apply(const Eigen::Vector2d& uv) const {
    return {sx * uv.x() + bx, sy * uv.y() + by};
  }
  // (2, n) pixel points.
  Eigen::Matrix2Xd apply(const Eigen::Matrix2Xd& uv) const;
  pose::Intrinsics apply(const pose::Intrinsics& K) const {
    return {sx * K.fx, sy * K.fy, sx * K.cx + bx, sy * K.cy + by};
  }
  // The source coordinate of a destination pixel, per axis (for resample()).
  AxisMap inverse_x() const { return {1 / sx, -bx / sx}; }
  AxisMap inverse_y() const { return {1 / sy, -by / sy}; }
};

// `second` after `first`.
ImageTransform compose(const ImageTransform& second, const ImageTransform& first);
// Resize from (src_w, src_h) to (dst_w, dst_h), pixel centres aligned (data/resample.h).
ImageTransform resize_transform(int src_w, int src_h, int dst_w, int dst_h);

struct AugmentOptions {
  double hue = 0.1;                     // max |hue shift|, fraction of the colour circle
  double saturation = 1.5;              // max factor
  double exposure = 1.5;                // max factor (HSV value)
  double jitter = 0.2;                  // max |scale - 1| and max |shift| / image size
  double background_probability = 0.5;  // chance to replace the background (needs a mask)
  uint8_t fill[3] = {127, 127, 127};    // colour of pixels shifted in from outside
  // Occlusion (needs a mask: the occluders go over its bounding box); 0 disables it.
  double occlusion_probability = 0.4;
  int occluders_max = 3;                            // 1..occluders_max per image
  double occlusion_min = 0.1, occlusion_max = 0.5;  // each: fraction of the box's area
  // Zoom views (not in the paper): with this probability (0: never, the default) the
  // scale and shift are replaced by the window the zoom pass of inference cuts around the
  // object (pipeline/zoom_window.h), with the object's keypoint box at a share drawn from
  // [zoom_fill_min, zoom_fill_max] of it and its centre off by up to zoom_offset of the
  // image's side, so the KPN learns the views its second pass sees (zoom_view()).
  double zoom_view_probability = 0;
  double zoom_fill_min = 0.3, zoom_fill_max = 0.5;
  double zoom_offset = 0.05;
  double zoom_max = 4;  // the window is at least 1/zoom_max of the image per side
};

// Random draws of one augmentation, in a fixed order so a seed gives the same result.
struct AugmentParams {
  double scale = 1, shift_x = 0, shift_y = 0;  // shift in pixels of the source image
  double dhue = 0, sat = 1, exposure = 1;
  bool replace_background = false;
  bool occlude = false;
};
AugmentParams sample_augment(int width, int height, const AugmentOptions& opt, Rng& rng);

// The scale-and-shift part as a pixel map of the source image (scale about the centre).
ImageTransform jitter_transform(int width, int height, const AugmentParams& p);

// A zoom view (AugmentOptions::zoom_view_probability): sets p's scale and shift so that
// jitter_transform() maps the window of side 1/scale of the image around the keypoint box
// [box_lo, box_hi] (source pixels, centres at integers) onto the whole image, the box at a
// share f ~ U(zoom_fill_min, zoom_fill_max) of the window (max of width and height shares,
// as zoom_window()) and its centre off the window's by up to zoom_offset of each side.
// False (p unchanged, nothing drawn beyond f) when the box takes f of the image already.
bool zoom_view(int width, int height, const Eigen::Vector2d& box_lo, const Eigen::Vector2d& box_hi,
               const AugmentOptions& opt, Rng& rng, AugmentParams& p);

// HSV jitter in place (RGB images): h += dhue (wrapping), s *= sat, v *= exposure, clamped.
void color_jitter(render::Image& image, double dhue, double sat, double exposure);

// Pixels where mask == 0 take the background's colour (same size required).
void replace_background(render::Image& image, const render::Image& mask,
                        const render::Image& background);

// Pastes 1..opt.occluders_max occluders over the bounding box of `mask`'s non-zero pixels
// in `image` (nothing when the mask is empty), each an ellipse or a star-shaped polygon of
// about occlusion_min..occlusion_max of the box's area, centred in the box and filled with
// backgrounds->sample() of its size (a photo crop, or procedural when the source has no
// folder or is null). The mask is left as it is.
void paste_occluders(render::Image& image, const render::Image& mask, const AugmentOptions& opt,
                     const BackgroundSource* backgrounds, Rng& rng);

// One augmented view at (out_w, out_h): the source warped by T = resize o jitter in one
// resampling pass, background replaced (when drawn and a mask is given), occluders pasted
// (when drawn and a mask is given; out_mask stays the object's), colours jittered. `mask` may be
// empty; `out_mask` is then cleared. Returns T (apply it to K or to keypoints). out and out_mask
// buffers are reused.
ImageTransform augment(const render::Image& image, const render::Image& mask, int out_w, int out_h,
                       const AugmentParams& p, const AugmentOptions& opt,
                       const BackgroundSource* backgrounds, Rng& rng, render::Image& out,
                       render::Image& out_mask);

}  // namespace cullnet::data
