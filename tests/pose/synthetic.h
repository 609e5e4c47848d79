// Seeded synthetic scenes for the pose tests: random object points, a random pose in front of a
// 640x480 camera, and their exact or noisy projections.
#pragma once

#include <Eigen/Core>
#include <random>

#include "pose/camera.h"
#include "pose/rotation.h"

namespace cullnet::pose::testing {

inline Intrinsics linemod_camera() {
  return {572.4114, 573.5704, 325.2611, 242.0489};
}

struct Scene {
  Eigen::Matrix3Xd Xw;  // (3, n) model points, metres
  Eigen::Matrix2Xd u;   // (2, n) pixels
  Pose pose;            // ground truth
};

// n points uniform in a 0.2 m cube (z spread 0 when planar), posed 0.5..1.5 m in front.
inline Scene make_scene(std::mt19937_64& rng, int n, double noise_px = 0, bool planar = false) {
  std::uniform_real_distribution<double> box(-0.1, 0.1), depth(0.5, 1.5), lateral(-0.1, 0.1);
  std::normal_distribution<double> noise(0.0, 1.0);
  Scene s;
  s.Xw.resize(3, n);
  for (int i = 0; i < n; ++i) s.Xw.col(i) << box(rng), box(rng), planar ? 0.0 : box(rng);
  s.pose.R = random_rotation(rng);
  s.pose.t << lateral(rng), lateral(rng), depth(rng);
  s.u = project(linemod_camera(), s.pose, s.Xw);
  if (noise_px > 0) {
    for (int i = 0; i < n; ++i) s.u.col(i) += noise_px * Eigen::Vector2d(noise(rng), noise(rng));
  }
  return s;
}

}  // namespace cullnet::pose::testing
