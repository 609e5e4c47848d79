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
  // One pass over the vertices, nothing allocated: training calls this for every patch
  // of every step, and two fresh (3, V) matrices per call went mostly to page faults
  // (docs/kernels.md, "train-cull's KPN pass").
  const Eigen::Matrix3d Rp = proposed.R, Rt = truth.R;
  const Eigen::Vector3d tp = proposed.t, tt = truth.t;
  const double inv_d = 1.0 / params.d_th, inv_norm = 1.0 / std::expm1(params.alpha);
  double sum = 0;
  for (Eigen::Index i = 0; i < vertices.cols(); ++i) {
    const Eigen::Vector3d v = vertices.col(i);
    const Eigen::Vector3d p = Rp * v + tp, q = Rt * v + tt;
    if (!(p.z() > 0) || !(q.z() > 0)) continue;
    const double du = K.fx * (p.x() / p.z() - q.x() / q.z());
    const double dv = K.fy * (p.y() / p.z() - q.y() / q.z());
    const double D = std::sqrt(du * du + dv * dv);
    if (D < params.d_th) sum += std::expm1(params.alpha * (1.0 - D * inv_d)) * inv_norm;  // eq. 1-3
  }
  return sum / static_cast<double>(vertices.cols());
}

}  // namespace cullnet::pose
