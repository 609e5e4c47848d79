// Bias correction of the depth (CullNet paper): on training images, the errors along z,
// e_z = t_z(ground truth) - t_z(estimate), are collected in a 400-bin histogram over their
// range; the centre of the fullest bin (the mode) is the offset added to every estimated t_z
// of that object. The offset is saved per object in a small JSON file:
//   {"format": "cullnet-bias-correction", "version": 1, "object": "<name>",
//    "bins": 400, "samples": N, "range_m": [lo, hi], "z_offset_m": <offset>}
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
};

// Mode of the histogram of `z_errors` (t_z gt - t_z est, metres). Ties go to the lower bin; a
// zero-width range gives that single value. Throws std::invalid_argument when empty, non-finite
// or bins <= 0.
BiasCorrection fit_z_bias(const std::string& object, const std::vector<double>& z_errors,
                          int bins = 400);

// t_z += z_offset.
Pose apply_bias(const BiasCorrection& bias, const Pose& estimate);

// Throws std::runtime_error naming the file on I/O errors, a wrong format/version, a missing
// or unknown key, or a non-finite offset.
void save_bias(const std::string& path, const BiasCorrection& bias);
BiasCorrection load_bias(const std::string& path);

}  // namespace cullnet::pose
