// Bias correction of the depth (CullNet paper): on training images, the errors along z,
// e_z = t_z(ground truth) - t_z(estimate), are collected in a 400-bin histogram over their
// range; the centre of the fullest bin (the mode) is the offset added to every estimated t_z
// of that object.
//
// The mode of a histogram is only meaningful when most poses are close: fitted on a few
// hundred poses of a weak network, 400 bins hold one or two errors each and the "mode" can
// land anywhere in the range (a demo run fitted -1.06 m on 200 validation images and took
// 2D < 5 px to 0). `check_z_bias` therefore accepts an offset only when it makes the
// median |e_z| of the samples it was fitted on smaller and, given the poses' errors with
// and without it, raises neither their median 2D reprojection error nor their median ADD
// (another demo run's -0.245 m lowered the median |e_z| from 0.177 to 0.158 m and still
// took 2D < 5 px from 2.8 % to 0); otherwise the file records the refusal and an offset
// of 0.
//
// The offset is saved per object in a small JSON file (version 2; version 1 files, without
// the last four keys, still load as accepted):
//   {"format": "cullnet-bias-correction", "version": 2, "object": "<name>",
//    "bins": 400, "samples": N, "range_m": [lo, hi], "z_offset_m": <offset applied>,
//    "fitted_offset_m": <the mode>, "accepted": true|false, "reason": "<why refused>",
//    "median_abs_ez_m": [before, after]}
#pragma once

#include <string>
#include <vector>

#include "pose/camera.h"

namespace cullnet::pose {

struct BiasCorrection {
  std::string object;
  double z_offset = 0;  // metres, added to the estimated t_z
  int bins = 400;
  long samples = 0;
  double range_lo = 0, range_hi = 0;
  double fitted_offset = 0;  // the histogram mode, whether applied or not
  bool accepted = true;      // false: z_offset is 0 and `reason` says why
  std::string reason;
  double median_abs_before = 0, median_abs_after = 0;  // median |e_z|, |e_z - fitted|
};

// Mode of the histogram of `z_errors` (t_z gt - t_z est, metres). Ties go to the lower bin; a
// zero-width range gives that single value. Throws std::invalid_argument when empty, non-finite
// or bins <= 0.
BiasCorrection fit_z_bias(const std::string& object, const std::vector<double>& z_errors,
                          int bins = 400);

// Fewest samples check_z_bias accepts an offset from.
constexpr long kMinBiasSamples = 20;

// The fitting poses' errors without and with the fitted offset (same order, same length):
// 2D reprojection (pixels) and ADD (metres), pose/metrics.h.
struct BiasEvidence {
  std::vector<double> proj_before, proj_after, add_before, add_after;
};

// Decides whether the fitted mode is applied: accepted when there are at least
// kMinBiasSamples errors and subtracting the mode lowers their median absolute value
// (the correction helps on the very poses it was fitted on). Fills fitted_offset, the two
// medians, accepted and reason; a refused correction gets z_offset = 0. `force` applies
// the mode anyway (the medians and the would-be reason are still recorded).
// With `evidence`, the offset must also not raise the median 2D error or the median ADD.
void check_z_bias(BiasCorrection& bias, const std::vector<double>& z_errors, bool force = false,
                  const BiasEvidence* evidence = nullptr);

// t_z += z_offset.
Pose apply_bias(const BiasCorrection& bias, const Pose& estimate);

// Throws std::runtime_error naming the file on I/O errors, a wrong format/version, a missing
// or unknown key, or a non-finite offset.
void save_bias(const std::string& path, const BiasCorrection& bias);
BiasCorrection load_bias(const std::string& path);

}  // namespace cullnet::pose
