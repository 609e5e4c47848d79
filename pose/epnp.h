// EPnP: Lepetit, Moreno-Noguer, Fua, "EPnP: An Accurate O(n) Solution to the PnP Problem",
// IJCV 2009. Written as the paper's steps, with its symbols:
// clang-format off
//   1. choose_control_points: c^w_1 = centroid of the X^w_i, c^w_2..4 along the principal
//      directions (sec. 3.1; 3 control points for planar points, sec. 3.4),
//   2. barycentric_coordinates: alpha_ij with X^w_i = sum_j alpha_ij c^w_j, sum_j alpha_ij = 1
//      (eq. 1-2),
//   3. fill_M: the 2n x 3m system M x = 0 in the camera-frame control points x (eq. 7),
//   4. null_space: x = sum_k beta_k v_k over the N right singular vectors of M (eq. 8),
//   5. betas for N = 1..4 from the inter-control-point distances (eq. 10-13, sec. 3.3),
//   6. gauss_newton on the betas (eq. 15),
//   7. compute R, t per N (absolute orientation) and keep the lowest reprojection error;
//   then, optionally, Levenberg-Marquardt on the full pose (pose/refine.h).
// clang-format on
//
// Two implementations of steps 1-7 share the rest: the reference, the functions of namespace
// epnp below on dynamic-size matrices, plain enough to check against the paper, and the
// default fast path (pose/epnp_fast.cpp), the same steps on fixed-size matrices without a
// heap allocation per call. The fast path scores fewer candidates (not the un-refined betas
// of N < N_max): it returns the reference's pose to rounding on exact data and mostly under
// noise, otherwise a pose whose reprojection error is close to the reference's.
// EPnPOptions::reference selects the reference; the tests compare the two.
//
// FAILURE CONTRACT: input that cannot give a pose returns PnPResult{ok = false, reason = "..."}
// (fewer than 4 points, NaN/Inf input or intrinsics, coincident or collinear 3D points, a
// degenerate M, or a solution behind the camera). Only a programming error -- 3D and 2D arrays
// of different lengths -- throws std::invalid_argument.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <string>

#include "pose/camera.h"
#include "pose/refine.h"

namespace cullnet::pose {

struct PnPResult {
  bool ok = false;
  std::string reason;                                                   // empty when ok
  Pose pose;                                                            // model -> camera
  double reprojection_error = std::numeric_limits<double>::infinity();  // mean px distance
  int N = 0;             // null-space dimension of the kept EPnP solution (1..4)
  bool planar = false;   // solved with 3 control points
  bool refined = false;  // LM refinement was run
};

struct EPnPOptions {
  bool refine = false;  // run refine_pose_lm on the EPnP pose
  RefineOptions refine_options;
  int gauss_newton_iterations = 10;  // on the betas (step 6)
  bool reference = false;  // the reference steps (namespace epnp) instead of the fast path
};

// Pose from the (3, n) model points Xw and their (2, n) pixel observations u.
PnPResult solve_epnp(const Intrinsics& K, const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
                     const EPnPOptions& options = {});

// Mean pixel distance between u and the projections of Xw under pose (infinite if any point has
// z <= 0 in the camera frame).
double mean_reprojection_error(const Intrinsics& K, const Pose& pose, const Eigen::Matrix3Xd& Xw,
                               const Eigen::Matrix2Xd& u);

// The steps, exposed so that tests can check each against the paper.
namespace epnp {

// (3, m) control points c^w_j, m = 4, or m = 3 when `planar`. The principal offsets are
// sqrt(lambda_k / n) v_k with (lambda_k, v_k) the eigenpairs of the scatter matrix.
Eigen::Matrix3Xd choose_control_points(const Eigen::Matrix3Xd& Xw, bool planar);

// (n, m) alpha_ij, eq. 1-2 (exact for m = 3 when the points lie in the control points' plane).
Eigen::MatrixXd barycentric_coordinates(const Eigen::Matrix3Xd& Xw, const Eigen::Matrix3Xd& cw);

// (2n, 3m) M of eq. 7; unknown x = [x^c_1; y^c_1; z^c_1; x^c_2; ...].
Eigen::MatrixXd fill_M(const Intrinsics& K, const Eigen::MatrixXd& alphas,
                       const Eigen::Matrix2Xd& u);

struct NullSpace {
  Eigen::MatrixXd v;            // (3m, N_max) eigenvectors of M^T M, smallest eigenvalue first
  Eigen::VectorXd eigenvalues;  // (3m) ascending
  bool degenerate = false;      // more than N_max (near-)zero eigenvalues
};
// N_max = 4 for m = 4 and 3 for m = 3.
NullSpace null_space(const Eigen::MatrixXd& M, int m);

// Betas for N = 1..N_max (sec. 3.3): N = 1 closed form, N = 2 and 3 by linearisation (eq. 13),
// N = 4 linearised on (beta_11, beta_12, beta_13, beta_14) as the authors' published code
// does (instead of the paper's relinearisation). Returns N_max betas (unused ones 0).
Eigen::VectorXd betas(const NullSpace& ns, const Eigen::Matrix3Xd& cw, int N);

// Gauss-Newton on all N_max betas minimising
//   sum_{(a,b)} (|x_a(beta) - x_b(beta)|^2 - |c^w_a - c^w_b|^2)^2   (eq. 15).
Eigen::VectorXd gauss_newton(const NullSpace& ns, const Eigen::Matrix3Xd& cw,
                             const Eigen::VectorXd& beta, int iterations);

// (3, m) camera-frame control points x = sum_k beta_k v_k.
Eigen::Matrix3Xd camera_control_points(const NullSpace& ns, const Eigen::VectorXd& beta);

// Rigid [R|t] with Xc ~ R Xw + t in least squares (absolute orientation by SVD, det R = +1).
Pose absolute_orientation(const Eigen::Matrix3Xd& Xw, const Eigen::Matrix3Xd& Xc);

}  // namespace epnp
}  // namespace cullnet::pose
