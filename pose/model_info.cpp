#include "pose/model_info.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "pose/keypoints.h"

namespace cullnet::pose {

namespace {

void check_points(const Eigen::Matrix3Xd& X, const char* who) {
  if (X.cols() == 0) throw std::invalid_argument(std::string(who) + ": no vertices");
  if (!X.allFinite()) throw std::invalid_argument(std::string(who) + ": non-finite vertex");
}

// Index of the column of X farthest from p, and that squared distance.
Eigen::Index farthest(const Eigen::Matrix3Xd& X, const Eigen::Vector3d& p, double* d2) {
  Eigen::Index best = 0;
  *d2 = (X.colwise() - p).colwise().squaredNorm().maxCoeff(&best);
  return best;
}

}  // namespace

double diameter_reference(const Eigen::Matrix3Xd& X) {
  check_points(X, "diameter_reference");
  double best2 = 0;
  for (Eigen::Index a = 0; a < X.cols(); ++a) {
    for (Eigen::Index b = a + 1; b < X.cols(); ++b) {
      best2 = std::max(best2, (X.col(a) - X.col(b)).squaredNorm());
    }
  }
  return std::sqrt(best2);
}

double diameter(const Eigen::Matrix3Xd& X) {
  check_points(X, "diameter");
  // Lower bound L: iterate farthest-point search until the pair stops growing (double normal).
  double L2 = 0, d2 = 0;
  Eigen::Index a = 0;
  for (int it = 0; it < 8; ++it) {
    const Eigen::Index b = farthest(X, X.col(a), &d2);
    if (d2 <= L2) break;
    L2 = d2;
    a = b;
  }
  const double L = std::sqrt(L2);
  // Upper bound on the distance from vertex a to any vertex: |X_a - c| + r.
  const Eigen::Vector3d c = 0.5 * (X.rowwise().minCoeff() + X.rowwise().maxCoeff());
  const Eigen::ArrayXd rc = (X.colwise() - c).colwise().norm().transpose().array();
  const double r = rc.maxCoeff();
  std::vector<Eigen::Index> keep;
  for (Eigen::Index i = 0; i < X.cols(); ++i) {
    if (rc(i) + r > L) keep.push_back(i);
  }
  Eigen::Matrix3Xd S(3, static_cast<Eigen::Index>(keep.size()));
  for (size_t k = 0; k < keep.size(); ++k) S.col(static_cast<Eigen::Index>(k)) = X.col(keep[k]);
  double best2 = L2;
  for (Eigen::Index i = 0; i + 1 < S.cols(); ++i) {
    const auto rest = S.rightCols(S.cols() - i - 1);
    best2 = std::max(best2, (rest.colwise() - S.col(i)).colwise().squaredNorm().maxCoeff());
  }
  return std::sqrt(best2);
}

ModelInfo compute_model_info(const Eigen::Matrix3Xd& vertices) {
  check_points(vertices, "compute_model_info");
  ModelInfo info;
  info.box_min = vertices.rowwise().minCoeff();
  info.box_max = vertices.rowwise().maxCoeff();
  info.diameter = diameter(vertices);
  info.keypoints = bounding_box_keypoints(info.box_min, info.box_max);
  return info;
}

}  // namespace cullnet::pose
