#include "pose/confidence.h"

#include <cmath>
#include <stdexcept>
#include <string>

namespace cullnet::pose {

namespace {

void check(const ConfidenceParams& p) {
  if (!(p.alpha > 0) || !(p.d_th > 0)) {
    throw std::invalid_argument(
        "confidence: alpha and d_th must be positive (alpha = " + std::to_string(p.alpha) +
        ", d_th = " + std::to_string(p.d_th) + ")");
  }
}

double c_of(double D, const ConfidenceParams& p) {
  if (!(D < p.d_th)) return 0.0;                                          // also NaN
  return std::expm1(p.alpha * (1.0 - D / p.d_th)) / std::expm1(p.alpha);  // eq. 1
}

}  // namespace

double confidence(double D, const ConfidenceParams& params) {
  check(params);
  return c_of(D, params);
}

double keypoint_confidence(const Eigen::Matrix2Xd& predicted, const Eigen::Matrix2Xd& truth,
                           const ConfidenceParams& params) {
  check(params);
  if (predicted.cols() != truth.cols() || predicted.cols() == 0) {
    throw std::invalid_argument("keypoint_confidence: " + std::to_string(predicted.cols()) +
                                " predicted vs " + std::to_string(truth.cols()) +
                                " ground-truth keypoints");
  }
  double sum = 0;
  for (Eigen::Index k = 0; k < truth.cols(); ++k) {
    sum += c_of((predicted.col(k) - truth.col(k)).norm(), params);
  }
  return sum / static_cast<double>(truth.cols());
}

double calibrated_confidence(const Intrinsics& K, const Eigen::Matrix3Xd& vertices,
                             const Pose& proposed, const Pose& truth,
                             const ConfidenceParams& params) {
  check(params);
  if (vertices.cols() == 0) throw std::invalid_argument("calibrated_confidence: no vertices");
  const Eigen::Matrix3Xd Pp = (proposed.R * vertices).colwise() + proposed.t;
  const Eigen::Matrix3Xd Pt = (truth.R * vertices).colwise() + truth.t;
  double sum = 0;
  for (Eigen::Index i = 0; i < vertices.cols(); ++i) {
    if (!(Pp(2, i) > 0) || !(Pt(2, i) > 0)) continue;
    const double du = K.fx * (Pp(0, i) / Pp(2, i) - Pt(0, i) / Pt(2, i));
    const double dv = K.fy * (Pp(1, i) / Pp(2, i) - Pt(1, i) / Pt(2, i));
    sum += c_of(std::hypot(du, dv), params);  // eq. 2-3
  }
  return sum / static_cast<double>(vertices.cols());
}

}  // namespace cullnet::pose
