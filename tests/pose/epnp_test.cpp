#include "pose/epnp.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <initializer_list>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "pose/epnp_detail.h"
#include "pose/epnp_eigen.h"
#include "pose/rotation.h"
#include "synthetic.h"

namespace cullnet::pose {
namespace {

using testing::linemod_camera;
using testing::make_scene;
using testing::Scene;

double rot_err_deg(const Pose& a, const Pose& b) {
  return rotation_angle(a.R, b.R) * 180 / M_PI;
}

void expect_exact(const Scene& s, const PnPResult& r, const std::string& what) {
  ASSERT_TRUE(r.ok) << r.reason << " " << what;
  EXPECT_LT((r.pose.R - s.pose.R).norm(), 1e-9) << what;
  EXPECT_LT((r.pose.t - s.pose.t).norm(), 1e-9) << what;
  EXPECT_LT(r.reprojection_error, 1e-6) << what;
}

TEST(EPnP, ExactCorrespondencesRecoverThePose) {
  std::mt19937_64 rng(1);
  for (int n : {5, 6, 9, 20, 100}) {
    for (int trial = 0; trial < 20; ++trial) {
      const Scene s = make_scene(rng, n);
      const PnPResult r = solve_epnp(linemod_camera(), s.Xw, s.u);
      expect_exact(s, r, "n=" + std::to_string(n) + " trial " + std::to_string(trial));
      EXPECT_FALSE(r.planar);
    }
  }
}

// With n = 4 the null space of M is the whole 4D kernel and the N = 4 linearisation (the
// authors' code, not the paper's relinearisation) is approximate: most minimal cases are exact,
// with LM nearly all. A result is never a silent garbage pose: whenever it claims a
// near-zero reprojection error it is the true pose.
TEST(EPnP, MinimalCaseOfFourPoints) {
  std::mt19937_64 rng(2);
  EPnPOptions lm;
  lm.refine = true;
  int plain_exact = 0, refined_exact = 0;
  for (int trial = 0; trial < 50; ++trial) {
    const Scene s = make_scene(rng, 4);
    for (const EPnPOptions& o : {EPnPOptions{}, lm}) {
      const PnPResult r = solve_epnp(linemod_camera(), s.Xw, s.u, o);
      const bool exact =
          r.ok && (r.pose.t - s.pose.t).norm() < 1e-9 && (r.pose.R - s.pose.R).norm() < 1e-9;
      if (r.ok && r.reprojection_error < 1e-6) {
        EXPECT_LT((r.pose.t - s.pose.t).norm(), 1e-6) << "trial " << trial;
      }
      (o.refine ? refined_exact : plain_exact) += exact;
    }
  }
  std::printf("n = 4: %d / 50 exact to 1e-9 without refinement, %d / 50 with LM\n", plain_exact,
              refined_exact);
  EXPECT_GE(plain_exact, 35);
  EXPECT_GE(refined_exact, 45);
}

TEST(EPnP, PlanarPointSets) {
  std::mt19937_64 rng(3);
  for (int n : {4, 6, 9, 30}) {
    for (int trial = 0; trial < 20; ++trial) {
      const Scene s = make_scene(rng, n, 0.0, /*planar=*/true);
      const PnPResult r = solve_epnp(linemod_camera(), s.Xw, s.u);
      expect_exact(s, r, "planar n=" + std::to_string(n) + " trial " + std::to_string(trial));
      EXPECT_TRUE(r.planar);
    }
  }
}

TEST(EPnP, BoxKeypointsOfAFlatObjectAreSolvedBothWays) {
  // 9 box keypoints of a box 1000x thinner in z than in x: near-planar, both branches run.
  std::mt19937_64 rng(4);
  for (int trial = 0; trial < 10; ++trial) {
    Scene s = make_scene(rng, 9);
    s.Xw.row(2) *= 1e-4;
    s.u = project(linemod_camera(), s.pose, s.Xw);
    expect_exact(s, solve_epnp(linemod_camera(), s.Xw, s.u), "flat trial " + std::to_string(trial));
  }
}

TEST(EPnP, RefinementReducesErrorUnderNoise) {
  std::mt19937_64 rng(5);
  EPnPOptions refine;
  refine.refine = true;
  double sum_plain = 0, sum_refined = 0;
  for (int trial = 0; trial < 50; ++trial) {
    const Scene s = make_scene(rng, 9, 2.0);
    const PnPResult a = solve_epnp(linemod_camera(), s.Xw, s.u);
    const PnPResult b = solve_epnp(linemod_camera(), s.Xw, s.u, refine);
    ASSERT_TRUE(a.ok && b.ok);
    EXPECT_TRUE(b.refined);
    // LM minimises the squared error; it may not lower the mean distance by much, never raise
    // the squared error.
    Eigen::VectorXd ra, rb;
    reprojection_residuals(linemod_camera(), a.pose, s.Xw, s.u, &ra, nullptr);
    reprojection_residuals(linemod_camera(), b.pose, s.Xw, s.u, &rb, nullptr);
    EXPECT_LE(rb.squaredNorm(), ra.squaredNorm() * (1 + 1e-12));
    sum_plain += (a.pose.t - s.pose.t).norm();
    sum_refined += (b.pose.t - s.pose.t).norm();
  }
  EXPECT_LT(sum_refined, sum_plain);
}

// Reports the accuracy table of EPnP (9 box-like points, 100 scenes per level) and checks
// that the error grows with the noise and stays small.
TEST(EPnP, NoiseLevelTable) {
  std::printf("noise_px  rot_med_deg  trans_med_mm  rot_med_deg(LM)  trans_med_mm(LM)\n");
  double prev = 0;
  for (double noise : {0.0, 0.5, 1.0, 2.0, 5.0}) {
    std::mt19937_64 rng(6);
    std::vector<double> re, te, rre, tre;
    EPnPOptions lm;
    lm.refine = true;
    for (int trial = 0; trial < 100; ++trial) {
      const Scene s = make_scene(rng, 9, noise);
      const PnPResult a = solve_epnp(linemod_camera(), s.Xw, s.u);
      const PnPResult b = solve_epnp(linemod_camera(), s.Xw, s.u, lm);
      ASSERT_TRUE(a.ok && b.ok) << a.reason << b.reason;
      re.push_back(rot_err_deg(a.pose, s.pose));
      te.push_back(1000 * (a.pose.t - s.pose.t).norm());
      rre.push_back(rot_err_deg(b.pose, s.pose));
      tre.push_back(1000 * (b.pose.t - s.pose.t).norm());
    }
    auto median = [](std::vector<double> v) {
      std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
      return v[v.size() / 2];
    };
    std::printf("%8.1f  %11.4f  %12.4f  %15.4f  %16.4f\n", noise, median(re), median(te),
                median(rre), median(tre));
    EXPECT_GE(median(te) + 1e-9, prev);
    prev = median(te);
    // 9 points in 0.2 m at 0.5..1.5 m: 5 px noise stays well under 5 degrees / 5 cm.
    EXPECT_LT(median(rre), 5.0);
    EXPECT_LT(median(tre), 50.0);
    if (noise == 0) {
      EXPECT_LT(median(te), 1e-6);
    }
  }
}

TEST(EPnP, FewerThanFourPointsFails) {
  std::mt19937_64 rng(7);
  const Scene s = make_scene(rng, 3);
  const PnPResult r = solve_epnp(linemod_camera(), s.Xw, s.u);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.reason.find("fewer than 4"), std::string::npos) << r.reason;
}

TEST(EPnP, NonFiniteInputFails) {
  std::mt19937_64 rng(8);
  Scene s = make_scene(rng, 6);
  Scene t = s;
  s.Xw(1, 2) = std::numeric_limits<double>::quiet_NaN();
  t.u(0, 4) = std::numeric_limits<double>::infinity();
  const PnPResult a = solve_epnp(linemod_camera(), s.Xw, s.u);
  const PnPResult b = solve_epnp(linemod_camera(), t.Xw, t.u);
  EXPECT_FALSE(a.ok);
  EXPECT_NE(a.reason.find("non-finite 3D point 2"), std::string::npos) << a.reason;
  EXPECT_FALSE(b.ok);
  EXPECT_NE(b.reason.find("non-finite 2D point 4"), std::string::npos) << b.reason;
  Intrinsics K = linemod_camera();
  K.fx = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(solve_epnp(K, t.Xw, project(linemod_camera(), t.pose, t.Xw)).ok);
}

TEST(EPnP, CollinearAndCoincidentPointsFail) {
  std::mt19937_64 rng(9);
  Scene s = make_scene(rng, 7);
  const Eigen::Vector3d a(0.01, -0.02, 0.03), d(0.3, 0.1, -0.2);
  for (int i = 0; i < 7; ++i) s.Xw.col(i) = a + (0.1 * i - 0.3) * d;
  s.u = project(linemod_camera(), s.pose, s.Xw);
  const PnPResult r = solve_epnp(linemod_camera(), s.Xw, s.u);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.reason.find("collinear"), std::string::npos) << r.reason;
  for (int i = 0; i < 7; ++i) s.Xw.col(i) = a;
  s.u = project(linemod_camera(), s.pose, s.Xw);
  const PnPResult c = solve_epnp(linemod_camera(), s.Xw, s.u);
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.reason.find("coincide"), std::string::npos) << c.reason;
}

TEST(EPnP, PointsBehindTheCameraFail) {
  std::mt19937_64 rng(10);
  int straddling = 0;
  for (bool planar : {false, true}) {
    for (int trial = 0; trial < 10; ++trial) {
      Scene s = make_scene(rng, 9, 0.0, planar);
      // Move the object behind the camera (and, second, half-way through the image plane).
      s.pose.t.z() = -s.pose.t.z();
      s.u = project(linemod_camera(), s.pose, s.Xw);
      const PnPResult r = solve_epnp(linemod_camera(), s.Xw, s.u);
      if (planar) {
        // A planar set behind the camera projects exactly like its point reflection in front,
        // a valid rigid pose: that one must be returned, in front, with zero error.
        ASSERT_TRUE(r.ok) << r.reason;
        EXPECT_LT(r.reprojection_error, 1e-6);
        EXPECT_TRUE(((r.pose.R * s.Xw).colwise() + r.pose.t).row(2).minCoeff() > 0);
      } else {
        EXPECT_FALSE(r.ok);
        EXPECT_NE(r.reason.find("behind the camera"), std::string::npos) << r.reason;
      }
      s.pose.t.z() = 0.02;  // near z = 0: the object straddles the camera plane in most trials
      s.u = project(linemod_camera(), s.pose, s.Xw);
      const PnPResult h = solve_epnp(linemod_camera(), s.Xw, s.u);
      const bool straddles = ((s.pose.R * s.Xw).colwise() + s.pose.t).row(2).minCoeff() < 0;
      if (straddles) {
        EXPECT_FALSE(h.ok) << "planar=" << planar << " trial " << trial;
        ++straddling;
      } else {
        expect_exact(s, h, "in front, near the camera");
      }
    }
  }
  EXPECT_GT(straddling, 10);
}

TEST(EPnP, DegenerateMIsReported) {
  // M = 0 (e.g. zero focal lengths reaching fill_M) has a 12-dimensional null space.
  const epnp::NullSpace ns = epnp::null_space(Eigen::MatrixXd::Zero(18, 12), 4);
  EXPECT_TRUE(ns.degenerate);
  std::mt19937_64 rng(11);
  const Scene s = make_scene(rng, 9);
  const Eigen::Matrix3Xd cw = epnp::choose_control_points(s.Xw, false);
  const Eigen::MatrixXd M =
      epnp::fill_M(linemod_camera(), epnp::barycentric_coordinates(s.Xw, cw), s.u);
  EXPECT_FALSE(epnp::null_space(M, 4).degenerate);
}

TEST(EPnP, MismatchedSizesThrow) {
  EXPECT_THROW(
      solve_epnp(linemod_camera(), Eigen::Matrix3Xd::Zero(3, 5), Eigen::Matrix2Xd::Zero(2, 4)),
      std::invalid_argument);
}

// The steps read like the paper; check their defining properties directly.
TEST(EPnPSteps, BarycentricCoordinatesReproduceThePoints) {
  std::mt19937_64 rng(12);
  for (bool planar : {false, true}) {
    const Scene s = make_scene(rng, 12, 0.0, planar);
    const Eigen::Matrix3Xd cw = epnp::choose_control_points(s.Xw, planar);
    const Eigen::MatrixXd alphas = epnp::barycentric_coordinates(s.Xw, cw);
    EXPECT_EQ(cw.cols(), planar ? 3 : 4);
    EXPECT_LT((cw * alphas.transpose() - s.Xw).norm(), 1e-12);                // eq. 1
    EXPECT_LT((alphas.rowwise().sum().array() - 1).abs().maxCoeff(), 1e-12);  // eq. 2
  }
}

TEST(EPnPSteps, TrueCameraControlPointsLieInTheNullSpaceOfM) {
  std::mt19937_64 rng(13);
  const Scene s = make_scene(rng, 9);
  const Eigen::Matrix3Xd cw = epnp::choose_control_points(s.Xw, false);
  const Eigen::MatrixXd M =
      epnp::fill_M(linemod_camera(), epnp::barycentric_coordinates(s.Xw, cw), s.u);
  Eigen::Matrix3Xd cc = (s.pose.R * cw).colwise() + s.pose.t;
  const Eigen::VectorXd x = Eigen::Map<const Eigen::VectorXd>(cc.data(), 12);
  EXPECT_LT((M * x).norm() / (M.norm() * x.norm()), 1e-12);  // eq. 7
}

TEST(EPnPSteps, AbsoluteOrientationIsExactOnRigidCopies) {
  std::mt19937_64 rng(14);
  const Scene s = make_scene(rng, 8);
  const Eigen::Matrix3Xd Xc = (s.pose.R * s.Xw).colwise() + s.pose.t;
  const Pose p = epnp::absolute_orientation(s.Xw, Xc);
  EXPECT_LT((p.R - s.pose.R).norm(), 1e-12);
  EXPECT_LT((p.t - s.pose.t).norm(), 1e-12);
  EXPECT_NEAR(p.R.determinant(), 1.0, 1e-12);
}

// The fast path (the default) against the reference steps (EPnPOptions::reference). The fast
// path scores fewer candidates (not the un-refined betas of N < N_max), so under noise it may
// return another pose where one of those would have won; what stays true is checked here, on
// well-conditioned problems, general and planar. Not n = 4 or 5: there M (2n, 12) has an exact
// null space of dimension 4 or 2 even with noise, any basis of it is an answer of an eigen
// solver, and the N = 1 and single-vector starts (so the local minimum Gauss-Newton reaches)
// depend on that basis: measured, the two paths then differed by up to 0.18 in |R_a - R_b| at
// n = 5 and 2 px, and not at all from n = 6.
struct FastPathCase {
  bool planar;
  int n;
  double noise;
};

std::vector<FastPathCase> fast_path_cases(std::initializer_list<double> noises) {
  std::vector<FastPathCase> cases;
  for (bool planar : {false, true}) {
    for (int n : {6, 9, 20, 100}) {
      for (double noise : noises) cases.push_back({planar, n, noise});
    }
  }
  return cases;
}

std::string describe(const FastPathCase& c, int trial) {
  return "planar=" + std::to_string(c.planar) + " n=" + std::to_string(c.n) +
         " noise=" + std::to_string(c.noise) + " trial " + std::to_string(trial);
}

// Exact correspondences: every candidate path ends at the true pose, so both return it.
TEST(EPnPFastPath, SamePoseAsTheReferenceOnExactData) {
  std::mt19937_64 rng(15);
  EPnPOptions ref;
  ref.reference = true;
  for (const FastPathCase& c : fast_path_cases({0.0})) {
    for (int trial = 0; trial < 20; ++trial) {
      const Scene s = make_scene(rng, c.n, c.noise, c.planar);
      const PnPResult a = solve_epnp(linemod_camera(), s.Xw, s.u);
      const PnPResult b = solve_epnp(linemod_camera(), s.Xw, s.u, ref);
      const std::string what = describe(c, trial);
      ASSERT_TRUE(a.ok && b.ok) << what << ": " << a.reason << " / " << b.reason;
      EXPECT_EQ(a.planar, b.planar) << what;
      EXPECT_LT((a.pose.R - b.pose.R).norm(), 1e-9) << what;
      EXPECT_LT((a.pose.t - b.pose.t).norm(), 1e-9) << what;
      EXPECT_LT(a.reprojection_error, 1e-6) << what;
    }
  }
}

// 1 and 2 px: both succeed or fail alike; mostly the same pose (where the same candidate
// wins), otherwise one whose reprojection error is close to the reference's. Measured on
// these scenes: the same pose in 159 of 160 (the other's error 0.2 % above the
// reference's); scoring no un-refined betas at all would give the same pose in 132.
TEST(EPnPFastPath, MostlyTheReferencesPoseUnderNoise) {
  std::mt19937_64 rng(15);
  EPnPOptions ref;
  ref.reference = true;
  int same = 0, solved = 0;
  double worst_ratio = 0, best_ratio = 2;
  for (const FastPathCase& c : fast_path_cases({1.0, 2.0})) {
    for (int trial = 0; trial < 10; ++trial) {
      const Scene s = make_scene(rng, c.n, c.noise, c.planar);
      const PnPResult a = solve_epnp(linemod_camera(), s.Xw, s.u);
      const PnPResult b = solve_epnp(linemod_camera(), s.Xw, s.u, ref);
      const std::string what = describe(c, trial);
      // Both fail alike where they fail (a noisy n = 6 set seen behind the camera).
      ASSERT_EQ(a.ok, b.ok) << what << ": " << a.reason << " / " << b.reason;
      ASSERT_EQ(a.reason, b.reason) << what;
      if (!a.ok) continue;
      ++solved;
      EXPECT_EQ(a.planar, b.planar) << what;
      // The fast path's candidates are the reference's less some (up to rounding, and the
      // Gauss-Newton stop): it does no better, and here never much worse.
      const double ratio = a.reprojection_error / b.reprojection_error;
      EXPECT_GT(ratio, 1 - 1e-6) << what;
      EXPECT_LT(ratio, 1.5) << what;
      worst_ratio = std::max(worst_ratio, ratio);
      best_ratio = std::min(best_ratio, ratio);
      same += (a.pose.R - b.pose.R).norm() < 1e-7 && (a.pose.t - b.pose.t).norm() < 1e-7;
    }
  }
  std::printf("same pose as the reference in %d of %d noisy scenes, error ratio %.9f..%.4f\n", same,
              solved, best_ratio, worst_ratio);
  EXPECT_GE(same, solved * 95 / 100);
}

// The accuracy the fast path trades nothing for: median rotation and translation errors
// within 1 % of the reference's at 1 and 2 px (9 box-like points, 200 scenes).
TEST(EPnPFastPath, SameMedianErrorsAsTheReference) {
  EPnPOptions ref;
  ref.reference = true;
  auto median = [](std::vector<double> v) {
    std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  for (double noise : {1.0, 2.0}) {
    std::mt19937_64 rng(16);
    std::vector<double> rot_fast, rot_ref, trans_fast, trans_ref;
    for (int trial = 0; trial < 200; ++trial) {
      const Scene s = make_scene(rng, 9, noise);
      const PnPResult a = solve_epnp(linemod_camera(), s.Xw, s.u);
      const PnPResult b = solve_epnp(linemod_camera(), s.Xw, s.u, ref);
      ASSERT_TRUE(a.ok && b.ok) << a.reason << " / " << b.reason;
      rot_fast.push_back(rot_err_deg(a.pose, s.pose));
      rot_ref.push_back(rot_err_deg(b.pose, s.pose));
      trans_fast.push_back((a.pose.t - s.pose.t).norm());
      trans_ref.push_back((b.pose.t - s.pose.t).norm());
    }
    std::printf(
        "noise %.0f px: median rotation error %.6f deg (fast), %.6f (reference); "
        "translation %.3f mm, %.3f\n",
        noise, median(rot_fast), median(rot_ref), 1000 * median(trans_fast),
        1000 * median(trans_ref));
    EXPECT_LE(median(rot_fast), 1.01 * median(rot_ref));
    EXPECT_LE(median(trans_fast), 1.01 * median(trans_ref));
  }
}

// Degenerate and invalid input gives the same failure, with the same reason, on both paths.
TEST(EPnPFastPath, SameFailuresAsTheReference) {
  std::mt19937_64 rng(17);
  EPnPOptions ref;
  ref.reference = true;
  std::vector<Scene> cases;
  Scene s = make_scene(rng, 7);
  const Eigen::Vector3d a(0.01, -0.02, 0.03), d(0.3, 0.1, -0.2);
  for (int i = 0; i < 7; ++i) s.Xw.col(i) = a + (0.1 * i - 0.3) * d;  // collinear
  s.u = project(linemod_camera(), s.pose, s.Xw);
  cases.push_back(s);
  for (int i = 0; i < 7; ++i) s.Xw.col(i) = a;  // coincident
  cases.push_back(s);
  cases.push_back(make_scene(rng, 3));  // too few
  s = make_scene(rng, 6);
  s.u(0, 4) = std::numeric_limits<double>::infinity();
  cases.push_back(s);
  for (bool planar : {false, true}) {  // behind the camera, and straddling its plane
    for (double z : {-1.0, 0.02}) {
      for (int trial = 0; trial < 5; ++trial) {
        s = make_scene(rng, 9, 0.0, planar);
        s.pose.t.z() = z;
        s.u = project(linemod_camera(), s.pose, s.Xw);
        cases.push_back(s);
      }
    }
  }
  int failures = 0;
  for (size_t c = 0; c < cases.size(); ++c) {
    const PnPResult f = solve_epnp(linemod_camera(), cases[c].Xw, cases[c].u);
    const PnPResult r = solve_epnp(linemod_camera(), cases[c].Xw, cases[c].u, ref);
    EXPECT_EQ(f.ok, r.ok) << "case " << c;
    EXPECT_EQ(f.reason, r.reason) << "case " << c;
    failures += !f.ok;
  }
  EXPECT_GE(failures, 9);
  // Zero focal lengths reach M as zero columns: a degenerate M on both paths.
  Intrinsics K = linemod_camera();
  K.fx = 0;
  EXPECT_EQ(solve_epnp(K, cases[4].Xw, cases[4].u).reason,
            solve_epnp(K, cases[4].Xw, cases[4].u, ref).reason);
}

// The fixed-size eigen solver of the fast path (pose/epnp_eigen.h) against Eigen's on a table:
// M^T M of general and planar scenes (with 4, 2, 1 and 1 zero eigenvalues for n = 4, 5, 6, 9),
// a random positive definite matrix, a diagonal one (already tridiagonal), one with a
// repeated eigenvalue, and zero.
template <int n>
void expect_same_eigen(const Eigen::Matrix<double, n, n>& A, const std::string& what) {
  Eigen::Matrix<double, n, 1> lambda;
  Eigen::Matrix<double, n, n> V;
  ASSERT_TRUE(epnp::detail::symmetric_eigen<n>(A, &lambda, &V)) << what;
  // Checked on dynamic-size copies, as the reference's null_space solves it.
  const Eigen::MatrixXd Ad = A, Vd = V;
  const Eigen::VectorXd ld = lambda;
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(Ad);
  const double scale = std::max(Ad.norm(), 1e-300);
  EXPECT_LT((ld - eig.eigenvalues()).norm(), 1e-13 * scale) << what;
  for (int i = 0; i + 1 < n; ++i) EXPECT_LE(ld(i), ld(i + 1)) << what;
  EXPECT_LT((Ad * Vd - Vd * ld.asDiagonal()).norm(), 1e-13 * scale) << what;
  EXPECT_LT((Vd.transpose() * Vd - Eigen::MatrixXd::Identity(n, n)).norm(), 1e-13) << what;
}

TEST(EPnPFastPath, NullSpaceEigenSolverMatchesEigens) {
  std::mt19937_64 rng(18);
  for (bool planar : {false, true}) {
    for (int n : {4, 5, 6, 9, 100}) {
      for (double noise : {0.0, 2.0}) {
        const Scene s = make_scene(rng, n, noise, planar);
        const Eigen::Matrix3Xd cw = epnp::choose_control_points(s.Xw, planar);
        const Eigen::MatrixXd M =
            epnp::fill_M(linemod_camera(), epnp::barycentric_coordinates(s.Xw, cw), s.u);
        const Eigen::MatrixXd MtM = M.transpose() * M;
        const std::string what = "planar=" + std::to_string(planar) + " n=" + std::to_string(n) +
                                 " noise=" + std::to_string(noise);
        if (planar) {
          expect_same_eigen<9>(MtM, what);
        } else {
          expect_same_eigen<12>(MtM, what);
        }
      }
    }
  }
  const Eigen::MatrixXd G = Eigen::MatrixXd::Random(12, 12);
  expect_same_eigen<12>(G * G.transpose(), "random positive definite");
  Eigen::VectorXd d(12);
  for (int i = 0; i < 12; ++i) d(i) = (i * 7) % 12 - 3.5;
  expect_same_eigen<12>(d.asDiagonal().toDenseMatrix(), "diagonal");
  const Eigen::MatrixXd Q = Eigen::HouseholderQR<Eigen::MatrixXd>(G).householderQ();
  d << 0, 0, 0, 1, 1, 1, 1, 2, 3, 3, 5, 8;
  expect_same_eigen<12>(Q * d.asDiagonal() * Q.transpose(), "repeated eigenvalues");
  expect_same_eigen<12>(Eigen::Matrix<double, 12, 12>::Zero(), "zero");
  Eigen::Matrix<double, 12, 1> lambda;
  Eigen::Matrix<double, 12, 12> V;
  Eigen::Matrix<double, 12, 12> bad = G;
  bad(3, 5) = bad(5, 3) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(epnp::detail::symmetric_eigen<12>(bad, &lambda, &V));
}

// The fast path's rotations (Horn's quaternions) against the reference's SVD on cross-
// covariances of rigid, noisy, reflected and planar point sets; where the rotation is not
// well determined (H of rank 1, zero, not finite) it must decline, and the SVD decides.
TEST(EPnPFastPath, QuaternionRotationsMatchTheSVD) {
  std::mt19937_64 rng(19);
  std::normal_distribution<double> noise(0.0, 0.01);
  for (int kind = 0; kind < 4; ++kind) {
    for (int trial = 0; trial < 50; ++trial) {
      const Scene s = make_scene(rng, 9, 0.0, /*planar=*/kind == 3);
      Eigen::Matrix3Xd Xc = (s.pose.R * s.Xw).colwise() + s.pose.t;
      if (kind == 1) Xc = Xc.unaryExpr([&](double x) { return x + noise(rng); });
      if (kind == 2) Xc.row(0) *= -1;  // a reflection: det(H) < 0
      const Eigen::Matrix3d H = (Xc.colwise() - Xc.rowwise().mean()) *
                                (s.Xw.colwise() - s.Xw.rowwise().mean()).transpose();
      Eigen::Matrix3d R_plus, R_minus;
      const std::string what = "kind " + std::to_string(kind) + " trial " + std::to_string(trial);
      ASSERT_TRUE(epnp::detail::quaternion_rotations(H, &R_plus, &R_minus)) << what;
      // The reference: absolute orientation of the points, and of the flipped points.
      const Pose plus = epnp::absolute_orientation(s.Xw, Xc);
      const Pose minus = epnp::absolute_orientation(s.Xw, -Xc);
      EXPECT_LT((R_plus - plus.R).norm(), 1e-10) << what;
      EXPECT_LT((R_minus - minus.R).norm(), 1e-10) << what;
      EXPECT_NEAR(R_plus.determinant(), 1.0, 1e-12) << what;
      EXPECT_LT((R_minus.transpose() * R_minus - Eigen::Matrix3d::Identity()).norm(), 1e-12);
      if (kind == 0) {
        EXPECT_LT((R_plus - s.pose.R).norm(), 1e-10) << what;
      }
    }
  }
  Eigen::Matrix3d R_plus, R_minus;
  const Eigen::Vector3d a(0.1, -0.2, 0.3), b(0.5, 0.1, -0.1);
  EXPECT_FALSE(epnp::detail::quaternion_rotations(a * b.transpose(), &R_plus, &R_minus));
  EXPECT_FALSE(epnp::detail::quaternion_rotations(Eigen::Matrix3d::Zero(), &R_plus, &R_minus));
  Eigen::Matrix3d nan = Eigen::Matrix3d::Identity();
  nan(1, 2) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(epnp::detail::quaternion_rotations(nan, &R_plus, &R_minus));
}

}  // namespace
}  // namespace cullnet::pose
