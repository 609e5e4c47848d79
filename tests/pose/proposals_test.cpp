#include "pose/proposals.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <vector>

#include "pose/confidence.h"

namespace cullnet::pose {
namespace {

double logit(double p) {
  return std::log(p / (1 - p));
}

// A (C, H, W) output filled with seeded random values.
std::vector<float> random_output(const KpnLayout& L, int H, int W, std::mt19937_64& rng) {
  std::normal_distribution<float> n01(0.f, 1.f);
  std::vector<float> v(static_cast<size_t>(L.channels()) * H * W);
  for (float& x : v) x = n01(rng);
  return v;
}

void set(std::vector<float>& v, int H, int W, int c, int i, int j, double x) {
  v[(static_cast<size_t>(c) * H + i) * W + j] = static_cast<float>(x);
}

TEST(Confidence, EquationOne) {
  EXPECT_DOUBLE_EQ(confidence(0.0), 1.0);
  EXPECT_DOUBLE_EQ(confidence(30.0), 0.0);
  EXPECT_DOUBLE_EQ(confidence(45.0), 0.0);
  // D = 15: (e^1 - 1) / (e^2 - 1) by hand.
  EXPECT_NEAR(confidence(15.0), (std::exp(1.0) - 1) / (std::exp(2.0) - 1), 1e-15);
  EXPECT_NEAR(confidence(5.0, {1.0, 10.0}), (std::exp(0.5) - 1) / (std::exp(1.0) - 1), 1e-15);
  EXPECT_THROW(confidence(1.0, {0.0, 30.0}), std::invalid_argument);
  Eigen::Matrix2Xd a = Eigen::Matrix2Xd::Zero(2, 2), b = a;
  b(0, 1) = 15;  // one keypoint exact, one 15 px off
  EXPECT_NEAR(keypoint_confidence(a, b), 0.5 * (1 + confidence(15.0)), 1e-15);
}

TEST(Confidence, CalibratedConfidenceOfAKnownPixelShift) {
  const Intrinsics K{500, 500, 320, 240};
  Eigen::Matrix3Xd X(3, 3);
  X << 0, 0.1, -0.1, 0, 0.05, 0.02, 0, 0, 0.01;
  Pose gt;
  gt.t << 0, 0, 1.0;
  Pose est = gt;
  est.t.x() += 0.02 * gt.t.z() / 500 * 15 / 0.02;  // every point at z = 1 moves 15 px
  X.row(2).setZero();                              // so all vertices are at depth 1
  EXPECT_NEAR(calibrated_confidence(K, X, est, gt), confidence(15.0), 1e-12);
  EXPECT_DOUBLE_EQ(calibrated_confidence(K, X, gt, gt), 1.0);
}

// eq. 2-3 written out plainly (each vertex projected under both poses, eq. 1 on the
// distance) against the single-pass version, on random poses of a random cloud, with
// vertices behind the camera (they count 0) and distances on both sides of d_th.
TEST(Confidence, CalibratedConfidenceMatchesThePlainSum) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n01(0, 1);
  const Intrinsics K{572, 573, 325, 242};
  Eigen::Matrix3Xd X(3, 500);
  for (Eigen::Index i = 0; i < X.cols(); ++i)
    X.col(i) = 0.08 * Eigen::Vector3d(n01(rng), n01(rng), n01(rng));
  for (int trial = 0; trial < 20; ++trial) {
    Pose gt, est;
    gt.R = Eigen::AngleAxisd(n01(rng), Eigen::Vector3d(n01(rng), n01(rng), n01(rng)).normalized())
               .toRotationMatrix();
    gt.t = Eigen::Vector3d(0.1 * n01(rng), 0.1 * n01(rng), trial == 0 ? 0.05 : 0.7);
    est.R = Eigen::AngleAxisd(0.1 * n01(rng), Eigen::Vector3d::UnitY()).toRotationMatrix() * gt.R;
    est.t = gt.t + Eigen::Vector3d(0.02 * n01(rng), 0.02 * n01(rng), 0.05 * n01(rng));
    double sum = 0;
    for (Eigen::Index i = 0; i < X.cols(); ++i) {
      const Eigen::Vector3d p = est.R * X.col(i) + est.t, q = gt.R * X.col(i) + gt.t;
      if (p.z() <= 0 || q.z() <= 0) continue;
      const double du = K.fx * (p.x() / p.z() - q.x() / q.z());
      const double dv = K.fy * (p.y() / p.z() - q.y() / q.z());
      sum += confidence(std::hypot(du, dv));
    }
    EXPECT_NEAR(calibrated_confidence(K, X, est, gt), sum / X.cols(), 1e-12) << "trial " << trial;
  }
}

TEST(Proposals, DecodeCellFollowsTheContract) {
  const KpnLayout L{9, 3};
  const int H = 4, W = 5, iw = 640, ih = 480;
  std::vector<float> out(static_cast<size_t>(L.channels()) * H * W, 0.f);
  set(out, H, W, 0, 2, 3, logit(0.25));  // centre x: sigmoid -> 0.25
  set(out, H, W, 1, 2, 3, logit(0.75));  // centre y
  set(out, H, W, 2, 2, 3, -1.5);         // keypoint 1 x raw
  set(out, H, W, 3, 2, 3, 2.0);          // keypoint 1 y raw
  set(out, H, W, 18, 2, 3, logit(0.9));  // confidence
  set(out, H, W, 19 + 2, 2, 3, 3.0);     // class 2 wins
  const ScaleOutput s{out.data(), H, W};
  const Eigen::Matrix2Xd kp = decode_cell(s, L, 2, 3, iw, ih);
  EXPECT_NEAR(kp(0, 0), (0.25 + 3) / W * iw, 1e-4);
  EXPECT_NEAR(kp(1, 0), (0.75 + 2) / H * ih, 1e-4);
  EXPECT_NEAR(kp(0, 1), (-1.5 + 3) / W * iw, 1e-9);
  EXPECT_NEAR(kp(1, 1), (2.0 + 2) / H * ih, 1e-9);
  EXPECT_NEAR(kp(0, 5), 3.0 / W * iw, 1e-9);  // zero offsets sit on the top-left corner
  DecodeOptions o;
  o.image_width = iw;
  o.image_height = ih;
  o.top_k = 1;
  const auto top = top_k_proposals({s}, L, o);
  ASSERT_EQ(top.size(), 1u);
  EXPECT_EQ(top[0].cell_i, 2);
  EXPECT_EQ(top[0].cell_j, 3);
  EXPECT_NEAR(top[0].confidence, 0.9, 1e-6);
  EXPECT_EQ(top[0].class_id, 2);
  EXPECT_NEAR(top[0].class_score, std::exp(3.0) / (std::exp(3.0) + 2.0), 1e-6);
  // The free centre offset (a network trained with neighbour cells) skips the sigmoid.
  KpnLayout free = L;
  free.sigmoid_centre = false;
  set(out, H, W, 0, 2, 3, -0.5);
  const Eigen::Matrix2Xd kf = decode_cell(s, free, 2, 3, iw, ih);
  EXPECT_NEAR(kf(0, 0), (-0.5 + 3) / W * iw, 1e-9);
  EXPECT_NEAR(kf(1, 0), (logit(0.75) + 2) / H * ih, 1e-4);
  EXPECT_NEAR(kf(0, 1), kp(0, 1), 1e-9);
  EXPECT_NEAR(top_k_proposals({s}, free, o)[0].keypoints(0, 0), kf(0, 0), 1e-9);
}

TEST(Proposals, FastTopKEqualsDecodeAllThenSelect) {
  std::mt19937_64 rng(31);
  for (int classes : {0, 1, 3}) {
    const KpnLayout L{9, classes};
    const std::vector<std::pair<int, int>> grids = {{13, 13}, {26, 26}, {3, 5}};
    std::vector<std::vector<float>> data;
    std::vector<ScaleOutput> scales;
    for (auto [H, W] : grids) data.push_back(random_output(L, H, W, rng));
    for (size_t s = 0; s < grids.size(); ++s) {
      scales.push_back({data[s].data(), grids[s].first, grids[s].second});
    }
    for (bool per_class : {false, true}) {
      for (int k : {0, 1, 6, 50}) {
        DecodeOptions o;
        o.image_width = 416;
        o.image_height = 416;
        o.top_k = k;
        o.per_class = per_class;
        const auto ref = select_top_k(decode_all_proposals(scales, L, o), o);
        const auto fast = top_k_proposals(scales, L, o);
        ASSERT_EQ(ref.size(), fast.size());
        for (size_t p = 0; p < ref.size(); ++p) {
          EXPECT_EQ(ref[p].scale, fast[p].scale);
          EXPECT_EQ(ref[p].cell_i, fast[p].cell_i);
          EXPECT_EQ(ref[p].cell_j, fast[p].cell_j);
          EXPECT_EQ(ref[p].keypoints, fast[p].keypoints);
          if (p > 0 && !per_class) {
            EXPECT_GE(ref[p - 1].confidence, ref[p].confidence);
          }
        }
        if (!per_class) {
          EXPECT_EQ(ref.size(), std::min<size_t>(k, 13 * 13 + 26 * 26 + 15));
        } else {
          EXPECT_EQ(ref.size(), std::min<size_t>(k, 13 * 13 + 26 * 26 + 15) *
                                    static_cast<size_t>(std::max(classes, 1)));
        }
      }
    }
  }
}

TEST(Proposals, TargetsInvertTheDecoding) {
  const KpnLayout L{9, 1};
  const int H = 13, W = 13, iw = 416, ih = 416;
  std::mt19937_64 rng(32);
  std::uniform_real_distribution<double> px(10, 400);
  Eigen::Matrix2Xd gt(2, 9);
  for (int k = 0; k < 9; ++k) gt.col(k) << px(rng), px(rng);
  const ScaleTargets t = make_scale_targets(gt, 0, H, W, iw, ih);
  ASSERT_TRUE(t.has_cell);
  EXPECT_EQ(t.cell_j, static_cast<int>(gt(0, 0) / iw * W));
  EXPECT_EQ(t.cell_i, static_cast<int>(gt(1, 0) / ih * H));
  float mask_sum = 0;
  for (float m : t.mask) mask_sum += m;
  EXPECT_EQ(mask_sum, 1.f);
  EXPECT_EQ(t.mask[t.cell_i * W + t.cell_j], 1.f);
  EXPECT_GE(t.offsets.col(0).minCoeff(), 0.0);
  EXPECT_LT(t.offsets.col(0).maxCoeff(), 1.0);
  // Write the targets as network output (inverse sigmoid for the centre) and decode them back.
  std::vector<float> out(static_cast<size_t>(L.channels()) * H * W, 0.f);
  for (int k = 0; k < 9; ++k) {
    const double tx = k == 0 ? logit(t.offsets(0, k)) : t.offsets(0, k);
    const double ty = k == 0 ? logit(t.offsets(1, k)) : t.offsets(1, k);
    set(out, H, W, 2 * k, t.cell_i, t.cell_j, tx);
    set(out, H, W, 2 * k + 1, t.cell_i, t.cell_j, ty);
  }
  const ScaleOutput s{out.data(), H, W};
  EXPECT_LT((decode_cell(s, L, t.cell_i, t.cell_j, iw, ih) - gt).cwiseAbs().maxCoeff(), 1e-3);
  // Confidence targets: ~1 at the responsible cell, eq. 1 of the decoded keypoints elsewhere.
  const std::vector<float> conf = confidence_targets(s, L, gt, iw, ih);
  EXPECT_NEAR(conf[t.cell_i * W + t.cell_j], 1.0, 1e-4);
  const int oi = (t.cell_i + 5) % H, oj = (t.cell_j + 7) % W;
  EXPECT_NEAR(conf[oi * W + oj], confidence_target(decode_cell(s, L, oi, oj, iw, ih), gt), 1e-6);
  // Centre outside the image: no responsible cell.
  Eigen::Matrix2Xd off = gt;
  off(0, 0) = -3;
  EXPECT_FALSE(make_scale_targets(off, 0, H, W, iw, ih).has_cell);
  EXPECT_THROW(make_scale_targets(gt, 0, 0, W, iw, ih), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pose
