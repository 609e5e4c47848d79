// What the EPnP driver and reference steps (pose/epnp.cpp) share with the fixed-size steps
// (pose/epnp_fast.cpp): the principal axes of the 3D points, the candidate poses and their
// scoring. Not installed: solve_epnp (pose/epnp.h) is the API.
#pragma once

#include <Eigen/Core>
#include <array>
#include <stdexcept>

#include "pose/camera.h"

namespace cullnet::pose::epnp::detail {

// An eigenvalue of M^T M below this fraction of the largest counts as zero.
constexpr double kNullEigen = 1e-12;

// Mean and principal axes of the (3, n) points: the scatter sum_i (X_i - mean)(X_i - mean)^T
// is V diag(lambda) V^T with lambda ascending (sec. 3.1).
struct PrincipalAxes {
  Eigen::Vector3d mean;
  Eigen::Vector3d lambda;
  Eigen::Matrix3d V;
};
PrincipalAxes principal_axes(const Eigen::Matrix3Xd& Xw);

struct Candidate {
  Pose pose;
  double error = 0;  // mean px distance of the projections, whatever the sign of depth
  bool in_front = false;
  int N = 0;
  bool planar = false;
};

// Sets c->error and c->in_front from c->pose.
void evaluate(const Intrinsics& K, const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
              Candidate* c);

// The candidates of one solve, in the order they were made (the first of equal errors wins).
// A reference branch with m control points makes 4 (2 m - 1) of them (m starting betas and
// m - 1 single-vector ones, each before and after Gauss-Newton, each with both signs): 28
// for m = 4 and 20 for m = 3, so both branches fit without allocating; the fast path makes
// 16 and 12.
class Candidates {
 public:
  static constexpr int kCapacity = 48;
  void push(const Candidate& c) {
    if (size_ == kCapacity) throw std::logic_error("epnp: more candidates than kCapacity");
    items_[size_++] = c;
  }
  const Candidate* begin() const { return items_.data(); }
  const Candidate* end() const { return items_.data() + size_; }

 private:
  std::array<Candidate, kCapacity> items_;
  int size_ = 0;
};

// Steps 1-7 for m = 4 (or 3 when `planar`) control points on fixed-size matrices, with no
// allocation; appends the reference's candidates, in the same order, less the un-refined
// betas of N < N_max (pose/epnp_fast.cpp). Returns false when M is degenerate.
bool solve_with_m_fast(const Intrinsics& K, const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
                       const PrincipalAxes& axes, bool planar, int gn_iterations, Candidates* out);

// The fast path's absolute orientation from the cross-covariance H (3, 3) of the centred
// camera-frame and model points: the rotation maximising tr(R^T H), and the one for -H, by
// Horn's unit quaternions. False where the quaternion is not well determined (the fast path
// then takes the reference's SVD); R_plus and R_minus are then meaningless.
bool quaternion_rotations(const Eigen::Matrix3d& H, Eigen::Matrix3d* R_plus,
                          Eigen::Matrix3d* R_minus);

}  // namespace cullnet::pose::epnp::detail
