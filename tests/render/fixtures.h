// Shared helpers of the render tests: a camera, poses, a brute-force coverage counter.
#pragma once

#include <Eigen/Geometry>
#include <cstdlib>
#include <random>

#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/mask.h"
#include "tests/sanitized.h"

namespace cullnet::render::testing {

using cullnet::test::sanitized;

// 640 x 480, f = 500, principal point at a pixel centre.
inline pose::Intrinsics vga_camera() {
  return {500.0, 500.0, 320.0, 240.0};
}

inline pose::Pose make_pose(const Eigen::Vector3d& axis_angle, const Eigen::Vector3d& t) {
  pose::Pose p;
  const double a = axis_angle.norm();
  p.R =
      a > 0 ? Eigen::AngleAxisd(a, axis_angle / a).toRotationMatrix() : Eigen::Matrix3d::Identity();
  p.t = t;
  return p;
}

inline pose::Pose random_pose(std::mt19937& rng, double z) {
  std::uniform_real_distribution<double> u(-1, 1);
  Eigen::Vector3d axis(u(rng), u(rng), u(rng));
  return make_pose(axis.normalized() * 3.0 * std::abs(u(rng)), {0.05 * u(rng), 0.05 * u(rng), z});
}

inline pose::Mesh single_triangle(const pose::Mesh& m, int t) {
  pose::Mesh s;
  s.vertices.resize(3, 3);
  s.triangles.resize(3, 1);
  for (int k = 0; k < 3; ++k) {
    s.vertices.col(k) = m.vertices.col(m.triangles(k, t));
    s.triangles(k, 0) = k;
  }
  return s;
}

}  // namespace cullnet::render::testing
