// Rotation utilities on SO(3) used by EPnP, refinement and the metrics.
#pragma once

#include <Eigen/Core>
#include <random>

namespace cullnet::pose {

// [w]x, the cross-product matrix: skew(w) * v == w.cross(v).
Eigen::Matrix3d skew(const Eigen::Vector3d& w);

// Rodrigues' formula: the rotation by angle |w| about axis w/|w| (exact near w = 0).
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& w);

// Inverse of so3_exp for a rotation matrix R: the axis-angle vector with angle in [0, pi].
Eigen::Vector3d so3_log(const Eigen::Matrix3d& R);

// Angle in radians of the relative rotation Ra^T Rb: acos((trace - 1) / 2), clamped.
double rotation_angle(const Eigen::Matrix3d& Ra, const Eigen::Matrix3d& Rb);

// Nearest rotation (Frobenius) to a 3x3 matrix, by SVD with det = +1.
Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& A);

// Uniformly distributed rotation (from a normalised 4D Gaussian quaternion).
Eigen::Matrix3d random_rotation(std::mt19937_64& rng);

}  // namespace cullnet::pose
