// Rotations, keypoint order and conversion, model info, refinement Jacobian.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <random>

#include "meshes.h"
#include "pose/keypoints.h"
#include "pose/model_info.h"
#include "pose/refine.h"
#include "pose/rotation.h"
#include "synthetic.h"

namespace cullnet::pose {
namespace {

TEST(Rotation, ExpLogRoundTripAndAngle) {
  std::mt19937_64 rng(21);
  for (int i = 0; i < 50; ++i) {
    const Eigen::Matrix3d R = random_rotation(rng);
    EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
    EXPECT_LT((so3_exp(so3_log(R)) - R).norm(), 1e-10);
  }
  const Eigen::Vector3d w(0.1, -0.2, 0.3);
  EXPECT_NEAR(rotation_angle(Eigen::Matrix3d::Identity(), so3_exp(w)), w.norm(), 1e-12);
  EXPECT_LT((so3_exp(Eigen::Vector3d(1e-10, 0, 0)) - Eigen::Matrix3d::Identity()).norm(), 1e-9);
  EXPECT_LT((skew(w) * Eigen::Vector3d(1, 2, 3) - w.cross(Eigen::Vector3d(1, 2, 3))).norm(), 1e-15);
}

TEST(Keypoints, DocumentedOrder) {
  const Eigen::Vector3d lo(-1, -2, -3), hi(4, 5, 6);
  const Eigen::Matrix3Xd kp = bounding_box_keypoints(lo, hi);
  ASSERT_EQ(kp.cols(), kNumKeypoints);
  EXPECT_EQ(kp.col(0), Eigen::Vector3d(1.5, 1.5, 1.5));
  EXPECT_EQ(kp.col(1), Eigen::Vector3d(-1, -2, -3));  // corner 0
  EXPECT_EQ(kp.col(2), Eigen::Vector3d(-1, -2, 6));   // corner 1: z max
  EXPECT_EQ(kp.col(3), Eigen::Vector3d(-1, 5, -3));   // corner 2: y max
  EXPECT_EQ(kp.col(5), Eigen::Vector3d(4, -2, -3));   // corner 4: x max
  EXPECT_EQ(kp.col(8), Eigen::Vector3d(4, 5, 6));     // corner 7
  const Eigen::Matrix3Xd ssp = singleshotpose_keypoints(lo, hi);
  EXPECT_EQ(ssp.col(0), Eigen::Vector3d::Zero());
  EXPECT_EQ(ssp.rightCols(8), kp.rightCols(8));
}

TEST(Keypoints, SingleShotPoseLabelsConvertToBoxCentreProjection) {
  std::mt19937_64 rng(22);
  const Eigen::Vector3d lo(-0.03, -0.05, 0.01), hi(0.06, 0.02, 0.09);  // origin off-centre
  for (int i = 0; i < 20; ++i) {
    Pose pose;
    pose.R = random_rotation(rng);
    pose.t << 0.05, -0.02, 0.4 + 0.05 * i;
    const auto K = testing::linemod_camera();
    const Eigen::Matrix2Xd ours = project(K, pose, bounding_box_keypoints(lo, hi));
    const Eigen::Matrix2Xd theirs = project(K, pose, singleshotpose_keypoints(lo, hi));
    EXPECT_GT((ours.col(0) - theirs.col(0)).norm(), 1.0);  // the two centres really differ
    EXPECT_LT((from_singleshotpose_2d(theirs) - ours).norm(), 1e-8);
  }
  EXPECT_THROW(from_singleshotpose_2d(Eigen::Matrix2Xd::Zero(2, 8)), std::invalid_argument);
  EXPECT_THROW(from_singleshotpose_2d(Eigen::Matrix2Xd::Zero(2, 9)), std::invalid_argument);
}

TEST(ModelInfo, BoxAndSphere) {
  const Mesh box = testing::box_mesh(0.1, 0.2, 0.3);
  const ModelInfo info = compute_model_info(box);
  EXPECT_EQ(info.box_min, Eigen::Vector3d(-0.1, -0.2, -0.3));
  EXPECT_EQ(info.box_max, Eigen::Vector3d(0.1, 0.2, 0.3));
  EXPECT_NEAR(info.diameter, 2 * std::sqrt(0.01 + 0.04 + 0.09), 1e-15);
  EXPECT_EQ(info.keypoints, bounding_box_keypoints(info.box_min, info.box_max));
  const Mesh sphere = testing::sphere_mesh(0.25, 16, 24);  // poles and antipodal pairs exist
  EXPECT_NEAR(compute_model_info(sphere).diameter, 0.5, 1e-12);
  EXPECT_THROW(compute_model_info(Eigen::Matrix3Xd(3, 0)), std::invalid_argument);
}

TEST(ModelInfo, PrunedDiameterEqualsAllPairs) {
  std::mt19937_64 rng(23);
  std::normal_distribution<double> n01;
  for (int V : {1, 2, 3, 50, 777}) {
    Eigen::Matrix3Xd X(3, V);
    for (int i = 0; i < V; ++i) X.col(i) << 0.1 * n01(rng), 0.03 * n01(rng), 0.05 * n01(rng);
    EXPECT_DOUBLE_EQ(diameter(X), diameter_reference(X)) << "V=" << V;
  }
  // Points on a sphere: nothing can be pruned, still exact.
  const Mesh s = testing::sphere_mesh(1.0, 9, 13);  // odd slices: no exact antipodes
  EXPECT_DOUBLE_EQ(diameter(s.vertices), diameter_reference(s.vertices));
}

TEST(Refine, AnalyticJacobianMatchesFiniteDifferences) {
  std::mt19937_64 rng(24);
  const auto s = testing::make_scene(rng, 7);
  Pose p = s.pose;
  p.t += Eigen::Vector3d(0.01, -0.02, 0.03);
  const auto K = testing::linemod_camera();
  Eigen::VectorXd r, rp, rm;
  Eigen::MatrixXd J;
  reprojection_residuals(K, p, s.Xw, s.u, &r, &J);
  const double h = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Eigen::Matrix<double, 6, 1> d = Eigen::Matrix<double, 6, 1>::Zero();
    d(k) = h;
    Pose a = p, b = p;
    a.R = so3_exp(d.head<3>()) * p.R;
    a.t = p.t + d.tail<3>();
    b.R = so3_exp(-d.head<3>()) * p.R;
    b.t = p.t - d.tail<3>();
    reprojection_residuals(K, a, s.Xw, s.u, &rp, nullptr);
    reprojection_residuals(K, b, s.Xw, s.u, &rm, nullptr);
    const Eigen::VectorXd fd = (rp - rm) / (2 * h);
    EXPECT_LT((fd - J.col(k)).norm(), 1e-5 * (1 + fd.norm())) << "parameter " << k;
  }
}

TEST(Refine, ConvergesFromAPerturbedPose) {
  std::mt19937_64 rng(25);
  const auto s = testing::make_scene(rng, 9);
  Pose p = s.pose;
  p.R = so3_exp(Eigen::Vector3d(0.05, -0.03, 0.04)) * p.R;
  p.t += Eigen::Vector3d(0.01, 0.01, -0.03);
  const RefineResult r = refine_pose_lm(testing::linemod_camera(), s.Xw, s.u, p);
  EXPECT_LT(r.final_cost, 1e-16);
  EXPECT_LT((r.pose.t - s.pose.t).norm(), 1e-9);
  EXPECT_LE(r.final_cost, r.initial_cost);
}

}  // namespace
}  // namespace cullnet::pose
