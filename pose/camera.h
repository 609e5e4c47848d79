// Pinhole camera and rigid pose, OpenCV convention: x right, y down, z forward;
// pixel (0, 0) is the CENTRE of the top-left pixel.
#pragma once

#include <Eigen/Core>

namespace cullnet::pose {

struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  Eigen::Matrix3d K() const;
};

// Maps model coordinates to camera coordinates: X_cam = R X_model + t.
struct Pose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

// u = fx X/Z + cx, v = fy Y/Z + cy of the camera-frame point R X + t.
Eigen::Vector2d project(const Intrinsics& K, const Pose& pose, const Eigen::Vector3d& X);
// (2, V) pixel coordinates of the (3, V) model points.
Eigen::Matrix2Xd project(const Intrinsics& K, const Pose& pose, const Eigen::Matrix3Xd& X);

}  // namespace cullnet::pose
