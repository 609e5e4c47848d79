#include "data/synth_view.h"

#include <gtest/gtest.h>

#include <Eigen/LU>

#include "pose/keypoints.h"

namespace cullnet::data {
namespace {

Eigen::Matrix3Xd box_vertices(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  return pose::bounding_box_keypoints(lo, hi).rightCols(8);
}

TEST(SynthView, ObjectAlwaysFullyInViewAndDistanceInRange) {
  SynthOptions opt;
  const Eigen::Vector3d lo(-0.02, -0.05, 0.01), hi(0.06, 0.03, 0.09);  // off-origin box
  const Eigen::Matrix3Xd V = box_vertices(lo, hi);
  const SynthRange range = synth_range(V, opt);
  EXPECT_NEAR(range.radius, 0.5 * (hi - lo).norm(), 1e-12);
  EXPECT_GT(range.z_min, range.radius);
  EXPECT_GT(range.z_max, range.z_min);
  const Eigen::Vector3d centre = 0.5 * (lo + hi);
  Rng rng(3);
  double min_u = 1e9, max_u = -1e9;
  for (int i = 0; i < 500; ++i) {
    const SynthView v = sample_view(centre, range, opt, rng);
    EXPECT_NEAR(v.pose.R.determinant(), 1.0, 1e-9);
    EXPECT_LT((v.pose.R.transpose() * v.pose.R - Eigen::Matrix3d::Identity()).norm(), 1e-9);
    const Eigen::Vector3d c = v.pose.R * centre + v.pose.t;
    EXPECT_GE(c.z(), range.z_min - 1e-12);
    EXPECT_LE(c.z(), range.z_max + 1e-12);
    const Eigen::Matrix2Xd uv = pose::project(opt.K, v.pose, V);
    EXPECT_GE(uv.minCoeff(), -0.5);
    EXPECT_LE(uv.row(0).maxCoeff(), opt.width - 0.5);
    EXPECT_LE(uv.row(1).maxCoeff(), opt.height - 0.5);
    min_u = std::min(min_u, uv.row(0).minCoeff());
    max_u = std::max(max_u, uv.row(0).maxCoeff());
    EXPECT_NEAR(v.light_dir.norm(), 1.0, 1e-12);
    EXPECT_LE(v.light_dir.z(), 0.0);  // towards the camera
    EXPECT_GE(v.ambient, opt.ambient_min);
    EXPECT_LE(v.diffuse, opt.diffuse_max);
  }
  // Placement uses the whole image, not only its centre.
  EXPECT_LT(min_u, 0.15 * opt.width);
  EXPECT_GT(max_u, 0.85 * opt.width);
}

// The camera's direction seen from the object, R^T (-c / |c|), is uniform on the sphere:
// mean ~ 0 and second moments ~ I / 3.
TEST(SynthView, ViewDirectionsUniformOverTheSphere) {
  SynthOptions opt;
  const SynthRange range =
      synth_range(box_vertices({-0.05, -0.05, -0.05}, {0.05, 0.05, 0.05}), opt);
  Rng rng(8);
  const int n = 4000;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  Eigen::Matrix3d second = Eigen::Matrix3d::Zero();
  for (int i = 0; i < n; ++i) {
    const SynthView v = sample_view(Eigen::Vector3d::Zero(), range, opt, rng);
    const Eigen::Vector3d s = v.pose.R.transpose() * (-v.pose.t.normalized());
    mean += s / n;
    second += s * s.transpose() / n;
  }
  EXPECT_LT(mean.norm(), 0.05);
  EXPECT_LT((second - Eigen::Matrix3d::Identity() / 3).cwiseAbs().maxCoeff(), 0.03);
}

TEST(SynthView, SphereInView) {
  SynthOptions opt;
  EXPECT_TRUE(sphere_in_view({0, 0, 1}, 0.1, opt));
  EXPECT_FALSE(sphere_in_view({0, 0, 1}, 0.7, opt));
  // Touching the left border plane u = -0.5 at depth 1: x = (-0.5 - cx) / fx.
  const double x = (-0.5 - opt.K.cx) / opt.K.fx;
  EXPECT_FALSE(sphere_in_view({x + 0.01, 0, 1}, 0.02, opt));
  EXPECT_TRUE(sphere_in_view({x + 0.05, 0, 1}, 0.02, opt));
  opt.min_fill = 0.7;
  EXPECT_THROW(synth_range(box_vertices({0, 0, 0}, {1, 1, 1}), opt), std::invalid_argument);
}

TEST(SynthView, DeterministicForTheRngState) {
  SynthOptions opt;
  const SynthRange range =
      synth_range(box_vertices({-0.05, -0.05, -0.05}, {0.05, 0.05, 0.05}), opt);
  Rng a(5), b(5);
  for (int i = 0; i < 10; ++i) {
    const SynthView x = sample_view(Eigen::Vector3d::Zero(), range, opt, a);
    const SynthView y = sample_view(Eigen::Vector3d::Zero(), range, opt, b);
    EXPECT_EQ(x.pose.R, y.pose.R);
    EXPECT_EQ(x.pose.t, y.pose.t);
  }
}

}  // namespace
}  // namespace cullnet::data
