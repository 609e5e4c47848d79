#include "pose/keypoints.h"

#include <Eigen/Dense>
#include <stdexcept>
#include <string>

namespace cullnet::pose {

namespace {

Eigen::Vector3d corner(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int j) {
  return {(j & 4) ? hi.x() : lo.x(), (j & 2) ? hi.y() : lo.y(), (j & 1) ? hi.z() : lo.z()};
}

}  // namespace

Eigen::Matrix3Xd bounding_box_keypoints(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  Eigen::Matrix3Xd kp(3, kNumKeypoints);
  kp.col(0) = 0.5 * (lo + hi);
  for (int j = 0; j < 8; ++j) kp.col(j + 1) = corner(lo, hi, j);
  return kp;
}

Eigen::Matrix3Xd singleshotpose_keypoints(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  Eigen::Matrix3Xd kp = bounding_box_keypoints(lo, hi);
  kp.col(0).setZero();
  return kp;
}

Eigen::Matrix2Xd from_singleshotpose_2d(const Eigen::Matrix2Xd& ssp) {
  if (ssp.cols() != kNumKeypoints) {
    throw std::invalid_argument("from_singleshotpose_2d: expected 9 points, got " +
                                std::to_string(ssp.cols()));
  }
  if (!ssp.allFinite()) throw std::invalid_argument("from_singleshotpose_2d: non-finite point");
  Eigen::Matrix2Xd ours = ssp;
  // Each diagonal through image points a, b is the line n . x = n . a with normal n = perp(b - a).
  // Least squares over the 4 lines: sum n n^T x = sum n n^T a.
  Eigen::Matrix2d A = Eigen::Matrix2d::Zero();
  Eigen::Vector2d rhs = Eigen::Vector2d::Zero();
  double scale = 0;
  for (int j = 0; j < 4; ++j) {
    const Eigen::Vector2d a = ssp.col(1 + j), b = ssp.col(1 + (7 - j));
    Eigen::Vector2d n(-(b - a).y(), (b - a).x());
    const double len = n.norm();
    if (len == 0) continue;  // a diagonal seen end-on carries no line; the others still do
    n /= len;
    A += n * n.transpose();
    rhs += n * n.dot(a);
    scale += 1;
  }
  const Eigen::JacobiSVD<Eigen::Matrix2d> svd(A);
  if (scale < 2 || svd.singularValues()(1) < 1e-9 * scale) {
    throw std::invalid_argument(
        "from_singleshotpose_2d: projected box diagonals are parallel; centre undefined");
  }
  ours.col(0) = A.ldlt().solve(rhs);
  return ours;
}

}  // namespace cullnet::pose
