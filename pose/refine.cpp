#include "pose/refine.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "pose/rotation.h"

namespace cullnet::pose {

void reprojection_residuals(const Intrinsics& K, const Pose& pose, const Eigen::Matrix3Xd& Xw,
                            const Eigen::Matrix2Xd& u, Eigen::VectorXd* r, Eigen::MatrixXd* J) {
  const Eigen::Index n = Xw.cols();
  r->resize(2 * n);
  if (J != nullptr) J->resize(2 * n, 6);
  for (Eigen::Index i = 0; i < n; ++i) {
    const Eigen::Vector3d RX = pose.R * Xw.col(i);
    const Eigen::Vector3d P = RX + pose.t;
    const double iz = 1.0 / P.z();
    (*r)(2 * i) = K.fx * P.x() * iz + K.cx - u(0, i);
    (*r)(2 * i + 1) = K.fy * P.y() * iz + K.cy - u(1, i);
    if (J == nullptr) continue;
    // d pi / d P (2x3), and d P / d(w, dt) = [-[R X]x, I] for the left update.
    Eigen::Matrix<double, 2, 3> dpi;
    dpi << K.fx * iz, 0, -K.fx * P.x() * iz * iz, 0, K.fy * iz, -K.fy * P.y() * iz * iz;
    J->block<2, 3>(2 * i, 0) = -dpi * skew(RX);
    J->block<2, 3>(2 * i, 3) = dpi;
  }
}

RefineResult refine_pose_lm(const Intrinsics& K, const Eigen::Matrix3Xd& Xw,
                            const Eigen::Matrix2Xd& u, const Pose& initial,
                            const RefineOptions& options) {
  if (Xw.cols() != u.cols()) {
    throw std::invalid_argument("refine_pose_lm: " + std::to_string(Xw.cols()) + " 3D points but " +
                                std::to_string(u.cols()) + " 2D points");
  }
  RefineResult out;
  out.pose = initial;
  Eigen::VectorXd r, r_new;
  Eigen::MatrixXd J;
  reprojection_residuals(K, out.pose, Xw, u, &r, &J);
  double cost = 0.5 * r.squaredNorm();
  out.initial_cost = cost;
  double lambda = options.initial_lambda;
  for (int it = 0; it < options.max_iterations; ++it) {
    out.iterations = it + 1;
    const Eigen::Matrix<double, 6, 6> JtJ = J.transpose() * J;
    const Eigen::Matrix<double, 6, 1> g = J.transpose() * r;
    bool improved = false;
    double step = 0;
    // Raise the damping until a step lowers the cost (at most a few tries per iteration).
    for (int tries = 0; tries < 10 && !improved; ++tries) {
      Eigen::Matrix<double, 6, 6> A = JtJ;
      A.diagonal() += lambda * JtJ.diagonal().cwiseMax(1e-12);
      const Eigen::Matrix<double, 6, 1> delta = -A.ldlt().solve(g);
      step = delta.norm();
      if (!delta.allFinite()) break;
      Pose trial;
      trial.R = so3_exp(delta.head<3>()) * out.pose.R;
      trial.t = out.pose.t + delta.tail<3>();
      reprojection_residuals(K, trial, Xw, u, &r_new, nullptr);
      const double new_cost = 0.5 * r_new.squaredNorm();
      if (std::isfinite(new_cost) && new_cost < cost) {
        const double decrease = (cost - new_cost) / std::max(cost, 1e-300);
        out.pose = trial;
        cost = new_cost;
        lambda = std::max(lambda / 10, 1e-12);
        improved = true;
        if (decrease < options.cost_tolerance) step = 0;
      } else {
        lambda *= 10;
      }
    }
    if (!improved || step < options.step_tolerance) break;
    reprojection_residuals(K, out.pose, Xw, u, &r, &J);
  }
  out.final_cost = cost;
  return out;
}

}  // namespace cullnet::pose
