#include "data/dataset.h"

#include <Eigen/LU>
#include <cmath>
#include <sstream>

#include "pose/keypoints.h"

namespace cullnet::data {

void check_rotation(const Eigen::Matrix3d& R, double tol, const std::string& where) {
  if (!R.allFinite()) throw DataError(where + ": rotation has non-finite entries");
  const double orth = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  const double det = R.determinant();
  if (orth > tol || std::abs(det - 1.0) > tol) {
    std::ostringstream msg;
    msg << where << ": not a rotation (max |R^T R - I| = " << orth << ", det = " << det
        << ", tolerance " << tol << ")";
    throw DataError(msg.str());
  }
}

Eigen::Matrix3Xd bbox_keypoints(const ObjectInfo& info) {
  return pose::bounding_box_keypoints(info.min, info.min + info.size);
}

}  // namespace cullnet::data
