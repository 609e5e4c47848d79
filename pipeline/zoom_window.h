// The zoom pass (not in the paper): a second KPN forward on a window of the image around
// the first pass's most confident proposal, so that the object covers more of the
// network input and its keypoints are read at a finer scale of image pixels.
//
// Why: 2D < 5 px counts image pixels, while the KPN sees the image shrunk to its S x S
// input (320x240 to 160: 2x and 1.5x; a 640x480 photograph to 160: 4x and 3x), and its
// keypoint error is a few input pixels. The window keeps the image's aspect ratio, so the
// network sees the object stretched as in training (data/augment.h resizes the whole image
// to S x S); only its size in the input grows, to `fill` of the window, which should lie in
// the range of sizes the KPN was trained on (its scale jitter included). The measured
// effect is in docs/accuracy.md, "Zoom pass".
#pragma once

#include <Eigen/Core>
#include <string>

#include "data/dataset.h"
#include "pipeline/kpn_proposer.h"

namespace cullnet::pipeline {

// ZoomOptions::fill: the share the KPN file records (metadata `zoom_fill`, written by
// train-kpn: the median box share of its training images), off for a file without it.
inline constexpr double kZoomAuto = -1;

struct ZoomOptions {
  // 0: no zoom pass. Else the first pass's keypoint box (the 9 projected keypoints' extent)
  // takes this share of the window: max(box width / window width, box height / window
  // height) = fill. kZoomAuto: the KPN file's `zoom_fill`.
  double fill = kZoomAuto;
  // The window is at least 1/max_zoom of the image on each side (a box of collapsed
  // keypoints must not zoom onto a few pixels).
  double max_zoom = 4;
  // Zoom passes: each one after the first cuts its window around the previous pass's best
  // proposal. Two passes measured ahead of one on the `long` networks (docs/accuracy.md,
  // "Zoom pass"). At least 1; without a fill, none runs.
  int passes = 2;
  // Shift views of the last pass's window (the whole image when no zoom pass ran),
  // pipeline/shift_views.h: views in all, 1 = off, at most kMaxShiftViews. Four (the grid's
  // four phases) measured ahead of one on the `long` and `demo` networks (docs/accuracy.md,
  // "Shift views"); each view is one more KPN forward.
  int shift_views = 4;
};

// Throws std::invalid_argument unless fill is kZoomAuto, 0 or in (0, 1] and max_zoom >= 1
// (naming the value).
void check_zoom_options(const ZoomOptions& options);

// "auto", "off" or a number in (0, 1] -> ZoomOptions::fill; throws std::invalid_argument
// quoting the text otherwise.
double parse_zoom_fill(const std::string& text);

// The box share of an image's object instance: max(box width / W, box height / H) of its 9
// projected keypoints (ground truth). The median over the dataset's instances is what the
// KPN saw most (its scale jitter is symmetric about 1), so train-kpn records it as
// `zoom_fill`: the zoom pass then brings an object to the size the KPN knows best. 0 for a
// dataset without instances.
double median_box_share(const data::Dataset& dataset);

// The window of a width x height image whose aspect ratio it keeps, centred on the box of
// `keypoints` ((2, n) image pixels, pixel centres at integers), sized so that the box takes
// `fill` of it (ZoomOptions, resolved: kZoomAuto is not accepted here). False when there is
// nothing to zoom: fill 0, keypoints that
// are not finite, or a box that takes `fill` of the whole image already.
bool zoom_window(const Eigen::Matrix2Xd& keypoints, int width, int height,
                 const ZoomOptions& options, ImageWindow* window);

}  // namespace cullnet::pipeline
