#include "pipeline/ransac_pnp.h"

#include <gtest/gtest.h>

#include <random>

#include "pose/rotation.h"

namespace cullnet::pipeline {
namespace {

struct Scene {
  pose::Intrinsics K{500, 500, 320, 240};
  pose::Pose truth;
  Eigen::Matrix3Xd keypoints;  // (3, 9)
  std::vector<Eigen::Matrix2Xd> proposals;
};

// Six proposals of a box's 9 keypoints with 1 px noise; two of them are wrong (shifted
// by 60 px), as badly placed KPN cells are.
Scene make_scene(uint64_t seed) {
  Scene s;
  std::mt19937_64 rng(seed);
  s.truth.R = pose::random_rotation(rng);
  s.truth.t = Eigen::Vector3d(0.02, -0.01, 0.6);
  s.keypoints.resize(3, 9);
  s.keypoints.col(0).setZero();
  for (int j = 0; j < 8; ++j)
    s.keypoints.col(j + 1) =
        Eigen::Vector3d(j & 4 ? 0.05 : -0.05, j & 2 ? 0.04 : -0.04, j & 1 ? 0.03 : -0.03);
  std::normal_distribution<double> noise(0, 1.0);
  for (int p = 0; p < 6; ++p) {
    Eigen::Matrix2Xd u = pose::project(s.K, s.truth, s.keypoints);
    for (int i = 0; i < u.cols(); ++i) u.col(i) += Eigen::Vector2d(noise(rng), noise(rng));
    if (p == 1 || p == 4) u.row(0).array() += 60;
    s.proposals.push_back(u);
  }
  return s;
}

TEST(RansacPnp, RecoversThePoseDespiteOutlierProposals) {
  const Scene s = make_scene(3);
  Eigen::Matrix3Xd Xw;
  Eigen::Matrix2Xd u;
  pool_correspondences(s.keypoints, s.proposals, Xw, u);
  ASSERT_EQ(Xw.cols(), 54);
  const RansacResult r = ransac_pnp(s.K, Xw, u);
  ASSERT_TRUE(r.pnp.ok) << r.pnp.reason;
  EXPECT_GE(r.inliers.size(), 30u);
  EXPECT_LE(r.inliers.size(), 40u);  // the 18 shifted points are out
  EXPECT_LT(pose::rotation_angle(r.pnp.pose.R, s.truth.R), 0.05);
  EXPECT_LT((r.pnp.pose.t - s.truth.t).norm(), 0.01);
  // Plain EPnP on everything is pulled off by the outliers.
  const pose::PnPResult all = pose::solve_epnp(s.K, Xw, u);
  ASSERT_TRUE(all.ok);
  EXPECT_GT(all.reprojection_error, r.pnp.reprojection_error);
}

TEST(RansacPnp, DeterministicForASeed) {
  const Scene s = make_scene(5);
  Eigen::Matrix3Xd Xw;
  Eigen::Matrix2Xd u;
  pool_correspondences(s.keypoints, s.proposals, Xw, u);
  RansacOptions o;
  o.iterations = 20;
  const RansacResult a = ransac_pnp(s.K, Xw, u, o), b = ransac_pnp(s.K, Xw, u, o);
  ASSERT_TRUE(a.pnp.ok);
  EXPECT_EQ(a.inliers, b.inliers);
  EXPECT_EQ(a.pnp.pose.t, b.pnp.pose.t);
}

TEST(RansacPnp, BadInput) {
  const Scene s = make_scene(1);
  Eigen::Matrix3Xd Xw = s.keypoints.leftCols(3);
  Eigen::Matrix2Xd u = s.proposals[0].leftCols(3);
  EXPECT_FALSE(ransac_pnp(s.K, Xw, u).pnp.ok);
  EXPECT_THROW(ransac_pnp(s.K, s.keypoints, u), std::invalid_argument);
  Eigen::Matrix3Xd X2;
  Eigen::Matrix2Xd u2;
  EXPECT_THROW(pool_correspondences(s.keypoints, {u}, X2, u2), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pipeline
