// Shift views (pipeline/shift_views.h): the shifted windows, and the averaging of each
// hypothesis with its nearest counterpart in every view before EPnP.
#include "pipeline/shift_views.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "pipeline/zoom_window.h"
#include "pose/camera.h"

namespace cullnet::pipeline {
namespace {

TEST(ShiftViews, WindowsMoveByHalfAFinestCellOfTheWindow) {
  const ImageWindow w{10, 20, 160, 120};
  // Input 160: half a stride-8 cell is 4 input pixels, 4 image pixels in x (160 / 160)
  // and 3 in y (120 / 160).
  const double want[8][2] = {{4, 0}, {0, 3}, {4, 3}, {-4, 0}, {0, -3}, {-4, -3}, {4, -3}, {-4, 3}};
  for (int v = 1; v <= 8; ++v) {
    const ImageWindow s = shifted_window(w, 160, v);
    EXPECT_DOUBLE_EQ(s.x0, 10 + want[v - 1][0]) << "view " << v;
    EXPECT_DOUBLE_EQ(s.y0, 20 + want[v - 1][1]) << "view " << v;
    EXPECT_DOUBLE_EQ(s.width, 160) << "view " << v;
    EXPECT_DOUBLE_EQ(s.height, 120) << "view " << v;
  }
  // Input 320 halves the shift in image pixels.
  EXPECT_DOUBLE_EQ(shifted_window(w, 320, 1).x0, 12);
}

TEST(ShiftViews, BadViewsNameTheValue) {
  const ImageWindow w{0, 0, 64, 64};
  for (int v : {0, 9, -1}) {
    try {
      shifted_window(w, 160, v);
      FAIL() << "no throw for view " << v;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("got " + std::to_string(v)), std::string::npos)
          << e.what();
    }
  }
  EXPECT_THROW(shifted_window(w, 0, 1), std::invalid_argument);
  ZoomOptions o;
  for (int views : {0, kMaxShiftViews + 1}) {
    o.shift_views = views;
    try {
      check_zoom_options(o);
      FAIL() << "no throw for " << views << " shift views";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(
          std::string(e.what()).find("shift views must be in [1, 9], got " + std::to_string(views)),
          std::string::npos)
          << e.what();
    }
  }
  o.shift_views = 1;
  EXPECT_NO_THROW(check_zoom_options(o));
}

class AverageShiftViews : public ::testing::Test {
 protected:
  void SetUp() override {
    K_.fx = K_.fy = 300, K_.cx = 160, K_.cy = 120;
    // The 8 corners of a 10 cm box and its centre, 0.6 m in front of the camera.
    X_.resize(3, 9);
    for (int j = 0; j < 8; ++j)
      X_.col(j) << (j & 1 ? 0.05 : -0.05), (j & 2 ? 0.05 : -0.05), (j & 4 ? 0.05 : -0.05);
    X_.col(8).setZero();
    truth_.R = Eigen::AngleAxisd(0.4, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
    truth_.t << 0.02, -0.01, 0.6;
    u_ = pose::project(K_, truth_, X_);
    e_ = Eigen::Matrix2Xd::Zero(2, 9);
    for (int j = 0; j < 9; ++j) e_.col(j) << 1.5 * ((j % 3) - 1), 0.7 * ((j % 2) ? 1 : -1);
  }
  PoseHypothesis hyp(const Eigen::Matrix2Xd& kp, bool valid = true) const {
    PoseHypothesis h;
    h.keypoints = kp;
    h.valid = valid;
    h.kpn_confidence = 0.5;
    return h;
  }
  pose::Intrinsics K_;
  Eigen::Matrix3Xd X_;
  pose::Pose truth_;
  Eigen::Matrix2Xd u_, e_;
};

TEST_F(AverageShiftViews, TakesTheMeanWithTheNearestCounterpartOfEachView) {
  const Eigen::Matrix2Xd far = u_.array() + 100;
  std::vector<PoseHypothesis> hyps = {hyp(u_ + e_), hyp(u_, false), hyp(far + 3 * e_)};
  hyps[0].kpn_confidence = 0.9, hyps[0].row = 3, hyps[0].col = 4;
  const pose::Pose before = hyps[1].pose;
  // View 1: a farther one, the exact opposite error (mean: the truth), an invalid one at
  // the truth and a distant one. View 2: nothing within the radius of hyps[0].
  std::vector<std::vector<PoseHypothesis>> views = {
      {hyp(u_ + 4 * e_), hyp(u_ - e_), hyp(u_, false), hyp(far)}, {hyp(far + 0.5 * e_)}};
  const int averaged = average_shift_views(hyps, views, 10, K_, X_, false);
  // hyps[0] with u - e of view 1 (2|e| away, against 3|e| for u + 4e; the invalid one at
  // 1|e| does not count); hyps[2] with `far` of view 1 and `far + 0.5e` of view 2; the
  // invalid hypothesis untouched.
  EXPECT_EQ(averaged, 2);
  EXPECT_LT((hyps[0].keypoints - u_).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((hyps[0].pose.t - truth_.t).norm(), 1e-6);
  EXPECT_LT((hyps[0].pose.R - truth_.R).norm(), 1e-6);
  EXPECT_DOUBLE_EQ(hyps[0].kpn_confidence, 0.9);
  EXPECT_EQ(hyps[0].row, 3);
  EXPECT_EQ(hyps[0].col, 4);
  EXPECT_FALSE(hyps[1].valid);
  EXPECT_EQ(hyps[1].keypoints, u_);
  EXPECT_EQ(hyps[1].pose.t, before.t);
  const Eigen::Matrix2Xd want2 = (far + 3 * e_ + far + far + 0.5 * e_) / 3;
  EXPECT_LT((hyps[2].keypoints - want2).cwiseAbs().maxCoeff(), 1e-9);
}

TEST_F(AverageShiftViews, LeavesAHypothesisWithoutCounterpartsAsItWas) {
  std::vector<PoseHypothesis> hyps = {hyp(u_ + e_)};
  hyps[0].pose = truth_;
  const Eigen::Matrix2Xd far = u_.array() + 30;
  std::vector<std::vector<PoseHypothesis>> views = {{hyp(far)}, {}};
  EXPECT_EQ(average_shift_views(hyps, views, 10, K_, X_, false), 0);
  EXPECT_EQ(hyps[0].keypoints, u_ + e_);
  // The radius is a strict bound on the mean distance: 30 sqrt(2) px away counts at 43.
  EXPECT_EQ(average_shift_views(hyps, views, 43, K_, X_, false), 1);
  EXPECT_LT((hyps[0].keypoints - 0.5 * (u_ + e_ + far)).cwiseAbs().maxCoeff(), 1e-9);
  std::vector<PoseHypothesis> none;
  EXPECT_EQ(average_shift_views(none, views, 10, K_, X_, false), 0);
}

}  // namespace
}  // namespace cullnet::pipeline
