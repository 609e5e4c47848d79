// Pose error metrics (vertices in metres, pixels for the 2D error).
//   2D reprojection error: mean_i |pi(K, est, X_i) - pi(K, gt, X_i)|                (pixels)
//   ADD   (Hinterstoisser et al. 2012): mean_i |(R_e X_i + t_e) - (R_g X_i + t_g)|
//   ADD-S / ADI (symmetric objects):    mean_i min_j |(R_g X_i + t_g) - (R_e X_j + t_e)|
//   5 cm / 5 deg: |t_e - t_g| < 0.05 m and rotation_angle(R_e, R_g) < 5 degrees.
// A pose is "correct" when its error is strictly below the threshold (2D: 5 px; ADD: 10 % of
// the diameter); curves give that fraction at each threshold.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <vector>

#include "pose/camera.h"

namespace cullnet::pose {

double reprojection_error_2d(const Intrinsics& K, const Eigen::Matrix3Xd& vertices,
                             const Pose& estimate, const Pose& truth);
double add_error(const Eigen::Matrix3Xd& vertices, const Pose& estimate, const Pose& truth);
bool within_5cm_5deg(const Pose& estimate, const Pose& truth);

// Nearest-vertex queries over a fixed model (nanoflann k-d tree), built once per object.
// ADI is rigid-invariant, so the tree holds the model vertices themselves and each ground-truth
// vertex is mapped into the estimate's model frame: q_i = R_e^T (R_g X_i + t_g - t_e).
class AdiMetric {
 public:
  explicit AdiMetric(const Eigen::Matrix3Xd& vertices);  // throws when empty / non-finite
  ~AdiMetric();
  AdiMetric(AdiMetric&&) noexcept;
  AdiMetric& operator=(AdiMetric&&) noexcept;
  double operator()(const Pose& estimate, const Pose& truth) const;

 private:
  struct Tree;
  Eigen::Matrix3Xd vertices_;
  std::unique_ptr<Tree> tree_;
};

// Plain O(V^2) ADI, the reference for AdiMetric.
double adi_error_reference(const Eigen::Matrix3Xd& vertices, const Pose& estimate,
                           const Pose& truth);

// Fraction of errors strictly below `threshold` (0 for an empty list).
double accuracy_at(const std::vector<double>& errors, double threshold);

struct AccuracyCurve {
  std::vector<double> thresholds;
  std::vector<double> accuracy;  // same length
};
// `steps` + 1 evenly spaced thresholds from 0 to `max_threshold`.
AccuracyCurve accuracy_curve(const std::vector<double>& errors, double max_threshold, int steps);
// The paper's curves: 2D error 0..40 px (1 px steps), ADD(-S) 0..50 % of the diameter (1 %).
AccuracyCurve accuracy_curve_2d(const std::vector<double>& errors_px);
AccuracyCurve accuracy_curve_add(const std::vector<double>& errors_m, double diameter);

}  // namespace cullnet::pose
