#include "pose/camera.h"

#include <Eigen/Geometry>

namespace cullnet::pose {

Eigen::Matrix3d Intrinsics::K() const {
  Eigen::Matrix3d k;
  k << fx, 0, cx, 0, fy, cy, 0, 0, 1;
  return k;
}

Eigen::Vector2d project(const Intrinsics& K, const Pose& pose, const Eigen::Vector3d& X) {
  const Eigen::Vector3d c = pose.R * X + pose.t;
  return {K.fx * c.x() / c.z() + K.cx, K.fy * c.y() / c.z() + K.cy};
}

Eigen::Matrix2Xd project(const Intrinsics& K, const Pose& pose, const Eigen::Matrix3Xd& X) {
  const Eigen::Matrix3Xd c = (pose.R * X).colwise() + pose.t;
  Eigen::Matrix2Xd uv(2, X.cols());
  uv.row(0) = (K.fx * c.row(0).array() / c.row(2).array() + K.cx).matrix();
  uv.row(1) = (K.fy * c.row(1).array() / c.row(2).array() + K.cy).matrix();
  return uv;
}

}  // namespace cullnet::pose
