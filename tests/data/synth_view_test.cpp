#include "data/synth_view.h"

#include <gtest/gtest.h>

#include <Eigen/LU>
#include <algorithm>
#include <cmath>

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

// LINEMOD-like views: the camera's elevation above the plane normal to `up` stays in its
// range (and fills it, uniformly in sin(elevation)), and the object's up axis appears
// within +-inplane_max of the image's up.
TEST(SynthView, ElevationAndInPlaneRanges) {
  SynthOptions opt;
  opt.up = Eigen::Vector3d(0, 2, 0);  // not unit: normalised inside
  opt.elevation_min = 20;
  opt.elevation_max = 60;
  opt.inplane_max = 10;
  const SynthRange range =
      synth_range(box_vertices({-0.05, -0.05, -0.05}, {0.05, 0.05, 0.05}), opt);
  Rng rng(4);
  const int n = 3000;
  const double deg = 180 / M_PI;
  double lo = 90, hi = -90, twist_max = 0, mean_sin = 0;
  for (int i = 0; i < n; ++i) {
    const SynthView v = sample_view(Eigen::Vector3d::Zero(), range, opt, rng);
    const Eigen::Vector3d d = v.pose.t.normalized();        // viewing ray, camera frame
    const Eigen::Vector3d s = v.pose.R.transpose() * (-d);  // camera direction, model frame
    const double elevation = std::asin(s.y()) * deg;
    lo = std::min(lo, elevation), hi = std::max(hi, elevation);
    mean_sin += s.y() / n;
    // The model's up and the camera's up (-y), both made orthogonal to the viewing ray.
    Eigen::Vector3d up_img = v.pose.R.col(1) - v.pose.R.col(1).dot(d) * d;
    Eigen::Vector3d cam_up = -Eigen::Vector3d::UnitY() + d.y() * d;
    const double twist =
        std::acos(std::clamp(up_img.normalized().dot(cam_up.normalized()), -1.0, 1.0)) * deg;
    twist_max = std::max(twist_max, twist);
  }
  EXPECT_GE(lo, 20 - 1e-9);
  EXPECT_LE(hi, 60 + 1e-9);
  EXPECT_LT(lo, 21);
  EXPECT_GT(hi, 59);
  EXPECT_NEAR(mean_sin, 0.5 * (std::sin(20 / deg) + std::sin(60 / deg)), 0.01);
  EXPECT_LE(twist_max, 10 + 1e-6);
  EXPECT_GT(twist_max, 9);

  opt.elevation_min = 70;  // empty range
  EXPECT_THROW(synth_range(box_vertices({0, 0, 0}, {0.1, 0.1, 0.1}), opt), std::invalid_argument);
  opt.elevation_min = 0;
  opt.up = Eigen::Vector3d::Zero();
  EXPECT_THROW(synth_range(box_vertices({0, 0, 0}, {0.1, 0.1, 0.1}), opt), std::invalid_argument);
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
