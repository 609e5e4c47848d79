// Levenberg-Marquardt refinement of a full pose [R|t] on the reprojection error
//   E(R, t) = 1/2 sum_i |pi(K (R X_i + t)) - u_i|^2,
// with the rotation updated on the left, R <- so3_exp(w) R, t <- t + dt (6 parameters).
#pragma once

#include <Eigen/Core>

#include "pose/camera.h"

namespace cullnet::pose {

struct RefineOptions {
  int max_iterations = 20;
  double initial_lambda = 1e-3;   // LM damping, relative to the diagonal of J^T J
  double step_tolerance = 1e-12;  // stop when |delta| falls below this
  double cost_tolerance = 1e-14;  // stop when the relative cost decrease falls below this
};

struct RefineResult {
  Pose pose;
  double initial_cost = 0;  // E before and after, in px^2
  double final_cost = 0;
  int iterations = 0;
};

// Residuals r (2n) = projected - observed (u of point i at 2i, v at 2i+1) and, if J is not
// null, the analytic Jacobian (2n, 6) with respect to (w, dt) at the current pose.
void reprojection_residuals(const Intrinsics& K, const Pose& pose, const Eigen::Matrix3Xd& Xw,
                            const Eigen::Matrix2Xd& u, Eigen::VectorXd* r, Eigen::MatrixXd* J);

// Runs LM from `initial`; never increases E. Inputs must be finite and of equal size (the
// caller, e.g. solve_epnp, checks them); throws std::invalid_argument on a size mismatch.
RefineResult refine_pose_lm(const Intrinsics& K, const Eigen::Matrix3Xd& Xw,
                            const Eigen::Matrix2Xd& u, const Pose& initial,
                            const RefineOptions& options = {});

}  // namespace cullnet::pose
