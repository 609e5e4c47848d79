#include "pose/metrics.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>

#include "meshes.h"
#include "pose/bias_correction.h"
#include "pose/rotation.h"

namespace cullnet::pose {
namespace {

Pose at_depth(double z) {
  Pose p;
  p.t << 0, 0, z;
  return p;
}

TEST(Metrics, PureTranslationGivesKnownADD) {
  const Mesh m = testing::sphere_mesh(0.05, 10, 12);
  Pose gt = at_depth(1.0), est = gt;
  est.t += Eigen::Vector3d(0.003, -0.004, 0.0);  // 5 mm for every vertex
  EXPECT_NEAR(add_error(m.vertices, est, gt), 0.005, 1e-15);
  EXPECT_NEAR(adi_error_reference(m.vertices, est, gt), AdiMetric(m.vertices)(est, gt), 1e-15);
}

TEST(Metrics, SymmetricObjectRotatedAboutItsAxis) {
  // A 24-slice sphere mesh is symmetric under rotations by 2 pi / 24 about z.
  const Mesh m = testing::sphere_mesh(0.05, 8, 24);
  const Pose gt = at_depth(0.8);
  Pose est = gt;
  est.R = so3_exp(Eigen::Vector3d(0, 0, 2 * M_PI / 24 * 5));
  const AdiMetric adi(m.vertices);
  EXPECT_NEAR(adi(est, gt), 0.0, 1e-12);
  EXPECT_NEAR(adi_error_reference(m.vertices, est, gt), 0.0, 1e-12);
  EXPECT_GT(add_error(m.vertices, est, gt), 0.03);
}

TEST(Metrics, AdiTreeMatchesBruteForce) {
  std::mt19937_64 rng(41);
  const Mesh m = testing::sphere_mesh(0.07, 20, 31);
  const AdiMetric adi(m.vertices);
  AdiMetric moved = AdiMetric(m.vertices);  // moved-from tree keeps pointing at its own copy
  for (int i = 0; i < 5; ++i) {
    Pose gt = at_depth(1.0), est = gt;
    est.R = random_rotation(rng);
    est.t += Eigen::Vector3d(0.01 * i, -0.005, 0.02);
    EXPECT_NEAR(adi(est, gt), adi_error_reference(m.vertices, est, gt), 1e-12);
    EXPECT_NEAR(moved(est, gt), adi(est, gt), 1e-15);
  }
  EXPECT_THROW(AdiMetric(Eigen::Matrix3Xd(3, 0)), std::invalid_argument);
}

TEST(Metrics, KnownPixelShiftGivesKnown2DError) {
  const Intrinsics K{600, 600, 320, 240};
  Eigen::Matrix3Xd X = testing::box_mesh(0.05, 0.05, 0.0).vertices;  // all at model z = 0
  const Pose gt = at_depth(1.2);
  Pose est = gt;
  est.t.y() += 7.0 * 1.2 / 600;  // 7 px down at depth 1.2
  EXPECT_NEAR(reprojection_error_2d(K, X, est, gt), 7.0, 1e-10);
}

TEST(Metrics, FiveCmFiveDeg) {
  Pose gt = at_depth(1), est = gt;
  est.t.x() += 0.049;
  est.R = so3_exp(Eigen::Vector3d(0, 4.9 * M_PI / 180, 0));
  EXPECT_TRUE(within_5cm_5deg(est, gt));
  est.t.x() += 0.002;
  EXPECT_FALSE(within_5cm_5deg(est, gt));
  est.t.x() -= 0.002;
  est.R = so3_exp(Eigen::Vector3d(0, 5.1 * M_PI / 180, 0));
  EXPECT_FALSE(within_5cm_5deg(est, gt));
}

TEST(Metrics, AccuracyCurves) {
  const std::vector<double> e = {0.5, 1.5, 2.5, 10, 100};
  EXPECT_DOUBLE_EQ(accuracy_at(e, 2.5), 0.4);  // strictly below
  EXPECT_DOUBLE_EQ(accuracy_at({}, 1), 0.0);
  const AccuracyCurve c = accuracy_curve_2d(e);
  ASSERT_EQ(c.thresholds.size(), 41u);
  EXPECT_DOUBLE_EQ(c.thresholds.back(), 40.0);
  EXPECT_DOUBLE_EQ(c.accuracy[0], 0.0);
  EXPECT_DOUBLE_EQ(c.accuracy[2], 0.4);
  EXPECT_DOUBLE_EQ(c.accuracy[40], 0.8);
  const AccuracyCurve a = accuracy_curve_add({0.001, 0.02}, 0.1);
  ASSERT_EQ(a.thresholds.size(), 51u);
  EXPECT_DOUBLE_EQ(a.thresholds.back(), 0.05);
  EXPECT_DOUBLE_EQ(a.accuracy[10], 0.5);  // 10 % of the diameter = 1 cm
}

TEST(BiasCorrection, ModeOfHistogramSavedAndApplied) {
  std::mt19937_64 rng(42);
  std::normal_distribution<double> peak(0.012, 0.0005);
  std::uniform_real_distribution<double> spread(-0.05, 0.05);
  std::vector<double> e;
  for (int i = 0; i < 4000; ++i) e.push_back(peak(rng));
  for (int i = 0; i < 3000; ++i) e.push_back(spread(rng));  // the mean is not the mode
  const BiasCorrection b = fit_z_bias("ape", e);
  EXPECT_EQ(b.bins, 400);
  EXPECT_NEAR(b.z_offset, 0.012, 0.0006);
  const Pose p = apply_bias(b, at_depth(0.9));
  EXPECT_DOUBLE_EQ(p.t.z(), 0.9 + b.z_offset);
  const std::string path =
      (std::filesystem::temp_directory_path() / "cullnet_bias_test.json").string();
  save_bias(path, b);
  const BiasCorrection c = load_bias(path);
  EXPECT_EQ(c.object, "ape");
  EXPECT_DOUBLE_EQ(c.z_offset, b.z_offset);
  EXPECT_EQ(c.samples, 7000);
  std::ofstream(path) << R"({"format": "cullnet-bias-correction", "version": 1, "object": "a",
    "bins": 400, "samples": 1, "range_m": [0, 1], "z_offset_m": 0.1, "extra": 2})";
  EXPECT_THROW(load_bias(path), std::runtime_error);
  std::filesystem::remove(path);
  EXPECT_THROW(load_bias(path), std::runtime_error);
  EXPECT_THROW(fit_z_bias("x", {}), std::invalid_argument);
  EXPECT_DOUBLE_EQ(fit_z_bias("x", {0.25, 0.25}).z_offset, 0.25);
}

// The acceptance rule of check_z_bias: a mode that lowers the median |e_z| of its own
// samples is applied; a spurious one (a weak network's scattered errors with a stray
// cluster far away) is refused and 0 written; --force applies it anyway.
TEST(BiasCorrection, CheckAcceptsAHelpfulOffsetAndRefusesASpuriousOne) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> peak(0.012, 0.001);
  std::vector<double> good;
  for (int i = 0; i < 200; ++i) good.push_back(peak(rng));
  BiasCorrection a = fit_z_bias("cat", good);
  check_z_bias(a, good);
  EXPECT_TRUE(a.accepted) << a.reason;
  EXPECT_NEAR(a.z_offset, 0.012, 0.002);
  EXPECT_DOUBLE_EQ(a.z_offset, a.fitted_offset);
  EXPECT_LT(a.median_abs_after, a.median_abs_before);

  // Errors centred on 0, plus a tight clump of 12 at -1 m: 400 bins put the mode there.
  std::normal_distribution<double> wide(0.0, 0.05);
  std::vector<double> bad;
  for (int i = 0; i < 188; ++i) bad.push_back(wide(rng));
  for (int i = 0; i < 12; ++i) bad.push_back(-1.0 + 1e-4 * i);
  BiasCorrection r = fit_z_bias("cat", bad);
  ASSERT_LT(r.z_offset, -0.9);  // the spurious mode
  BiasCorrection forced = r;
  check_z_bias(r, bad);
  EXPECT_FALSE(r.accepted);
  EXPECT_DOUBLE_EQ(r.z_offset, 0.0);
  EXPECT_LT(r.fitted_offset, -0.9);
  EXPECT_NE(r.reason.find("does not lower the median"), std::string::npos) << r.reason;
  check_z_bias(forced, bad, /*force=*/true);
  EXPECT_FALSE(forced.accepted);
  EXPECT_DOUBLE_EQ(forced.z_offset, forced.fitted_offset);

  // A mode that lowers the median |e_z| but raises the poses' median 2D error or ADD is
  // refused too; one that lowers both is kept.
  BiasEvidence worse{std::vector<double>(200, 2.0), std::vector<double>(200, 3.0),
                     std::vector<double>(200, 0.05), std::vector<double>(200, 0.04)};
  BiasCorrection w = fit_z_bias("cat", good);
  check_z_bias(w, good, false, &worse);
  EXPECT_FALSE(w.accepted);
  EXPECT_DOUBLE_EQ(w.z_offset, 0.0);
  EXPECT_NE(w.reason.find("raises the median 2D error (2.00 px before, 3.00 px after)"),
            std::string::npos)
      << w.reason;
  worse.proj_after.assign(200, 1.5);
  worse.add_after.assign(200, 0.06);
  BiasCorrection w2 = fit_z_bias("cat", good);
  check_z_bias(w2, good, false, &worse);
  EXPECT_FALSE(w2.accepted);
  EXPECT_NE(w2.reason.find("raises the median ADD"), std::string::npos) << w2.reason;
  worse.add_after.assign(200, 0.03);
  BiasCorrection better = fit_z_bias("cat", good);
  check_z_bias(better, good, false, &worse);
  EXPECT_TRUE(better.accepted) << better.reason;
  worse.add_after.resize(3);
  EXPECT_THROW(check_z_bias(better, good, false, &worse), std::invalid_argument);

  // Too few samples.
  std::vector<double> few(good.begin(), good.begin() + kMinBiasSamples - 1);
  BiasCorrection f = fit_z_bias("cat", few);
  check_z_bias(f, few);
  EXPECT_FALSE(f.accepted);
  EXPECT_DOUBLE_EQ(f.z_offset, 0.0);

  // The verdict survives the file; version 1 files still load, as accepted.
  const std::string path =
      (std::filesystem::temp_directory_path() / "cullnet_bias_check_test.json").string();
  save_bias(path, r);
  const BiasCorrection c = load_bias(path);
  EXPECT_FALSE(c.accepted);
  EXPECT_DOUBLE_EQ(c.z_offset, 0.0);
  EXPECT_DOUBLE_EQ(c.fitted_offset, r.fitted_offset);
  EXPECT_EQ(c.reason, r.reason);
  std::ofstream(path) << R"({"format": "cullnet-bias-correction", "version": 1, "object": "a",
    "bins": 400, "samples": 1, "range_m": [0, 1], "z_offset_m": 0.1})";
  const BiasCorrection v1 = load_bias(path);
  EXPECT_TRUE(v1.accepted);
  EXPECT_DOUBLE_EQ(v1.z_offset, 0.1);
  std::filesystem::remove(path);
}

}  // namespace
}  // namespace cullnet::pose
