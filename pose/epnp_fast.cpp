// The EPnP steps of pose/epnp.cpp on matrices whose sizes are fixed at compile time by the
// number of control points m (4, or 3 for planar sets), so that a call allocates nothing.
// The same steps, the same starting betas and the same damped Gauss-Newton as the reference;
// what differs changes rounding, except the first item, which drops candidates:
//   - the un-refined betas of a start are scored only for N = N_max (the linearisation on all
//     m null vectors, whose un-refined pose often wins under noise); for N < N_max only the
//     Gauss-Newton result is: 16 candidates for m = 4 (12 for m = 3) instead of the
//     reference's 28 (20). The dropped ones seldom win on noisy scenes and do not move the
//     median errors (docs/kernels.md, "EPnP candidates"), but where one would have won the
//     pose differs from the reference's;
//   - M (2n, 3m) and the (n, m) alphas are never stored: one pass over the points makes
//     each point's alphas and adds its rows of M (eq. 7) to M^T M (3m, 3m), whose
//     eigenvectors come from the fixed-size solver of pose/epnp_eigen.h;
//   - the 2m - 1 starts run Gauss-Newton side by side, one SIMD lane each (Lanes below), on
//     |x_a - x_b|^2 = beta^T Q_p beta with Q_p = S^p^T S^p (m, m) made once, and a lane
//     stops once its step no longer changes its betas (kStepTolerance);
//   - the camera-frame points X^c_i = sum_j alpha_ij x^c_j are linear in the control points,
//     so absolute orientation's cross-covariance of the centred points is H = x^c B with
//     B = sum_i (alpha_i - mean alpha)(X^w_i - mean X^w)^T (m, 3), made in the same pass;
//   - the rotation is Horn's unit quaternion for H, and for -H (the sign-flipped control
//     points), found for all poses side by side (quaternion_rotations), with the reference's
//     SVD where the quaternion is not well determined.
// GCC 12 reports a false "'__Y' is used uninitialized" inside avx512fintrin.h
// (_mm512_rsqrt14_pd) where Eigen takes the square root of an AVX-512 packet (Lanes' sqrt
// below: rsqrt14 and two Newton steps, within a few ulp); the code is correct.
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <utility>

#include "pose/epnp_detail.h"
#include "pose/epnp_eigen.h"

namespace cullnet::pose::epnp::detail {
namespace {

// Gauss-Newton stops when a step changes no beta by more than this fraction of the largest
// |beta|: the next step would be below rounding (docs/kernels.md, "EPnP Gauss-Newton stop").
constexpr double kStepTolerance = 1e-10;
// The quaternion's eigenvalue counts as well separated when the adjugate of N - lambda I,
// whose columns are the eigenvector times the product of the gaps to the other three
// eigenvalues, is at least this fraction of |H|_F^3; below it the SVD decides
// (docs/kernels.md, "EPnP rotation by quaternion").
constexpr double kMinQuaternionGap = 1e-4;

template <int m>
struct Sizes {
  static constexpr int kPairs = m * (m - 1) / 2;        // control-point pairs (a, b), a < b
  static constexpr int kProducts = m * (m + 1) / 2;     // beta_k beta_l, k <= l
  using Vec = Eigen::Matrix<double, m, 1>;              // betas (N_max = m), one point's alphas
  using Control = Eigen::Matrix<double, 3, m>;          // control points, one per column
  using MtM = Eigen::Matrix<double, 3 * m, 3 * m>;      // M^T M
  using NullVectors = Eigen::Matrix<double, 3 * m, m>;  // v_1..v_m, smallest eigenvalue first
  using PairVec = Eigen::Matrix<double, kPairs, 1>;
};

template <int m>
constexpr std::array<std::pair<int, int>, Sizes<m>::kPairs> control_point_pairs() {
  std::array<std::pair<int, int>, Sizes<m>::kPairs> pairs{};
  int p = 0;
  for (int a = 0; a < m; ++a) {
    for (int b = a + 1; b < m; ++b, ++p) {
      pairs[p].first = a;  // (std::pair's assignment is not constexpr in C++17)
      pairs[p].second = b;
    }
  }
  return pairs;
}

// Column of beta_k beta_l (k <= l) among the products beta_11, beta_12, ..., beta_1m,
// beta_22, ..., beta_mm.
template <int m>
constexpr int product_index(int k, int l) {
  return k * m - k * (k - 1) / 2 + (l - k);
}

// Everything the betas, Gauss-Newton and the poses need from steps 1-4.
template <int m>
struct Problem {
  using S = Sizes<m>;
  typename S::Control cw;  // c^w_j
  typename S::NullVectors v;
  // S^p (3, m) per pair p = (a, b): column k is v_k[a] - v_k[b], the difference of null
  // vector k between the two control points.
  std::array<Eigen::Matrix<double, 3, m>, S::kPairs> Sp;
  // Q_p = S^p^T S^p (m, m), stacked: rows m p .. m p + m - 1 are Q_p, so that
  // |x_a - x_b|^2 = beta^T Q_p beta, and 2 Q_p beta is its gradient.
  Eigen::Matrix<double, m * S::kPairs, m> Q;
  // L of eq. 13 over all products: |x_a - x_b|^2 = sum_c L_pc beta_kl with c the column of
  // beta_k beta_l (product_index), L_pc = (2 - delta_kl) S_k . S_l.
  Eigen::Matrix<double, S::kPairs, S::kProducts> L;
  typename S::PairVec rho;    // rho_p = |c^w_a - c^w_b|^2
  typename S::Vec alpha_bar;  // mean alpha_i
  Eigen::Matrix<double, m, 3> B;
};

// Steps 1-3 in one pass: control points (sec. 3.1) from the principal axes, each point's
// alphas (eq. 1-2) and its two rows of M (eq. 7) added to M^T M, block by block.
template <int m>
void fill_MtM(const Intrinsics& K, const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
              const PrincipalAxes& axes, Problem<m>* pr, typename Sizes<m>::MtM* MtM) {
  using Mm = Eigen::Matrix<double, m, m>;
  const Eigen::Index n = Xw.cols();
  const double nd = static_cast<double>(n);
  pr->cw.col(0) = axes.mean;
  for (int j = 1; j < m; ++j) {
    const int k = 3 - j;  // largest principal direction first
    pr->cw.col(j) = axes.mean + std::sqrt(std::max(axes.lambda(k), 0.0) / nd) * axes.V.col(k);
  }
  // alpha_i1..: X^w_i - c^w_1 = C (alpha_i2, ...)^T with C = [c^w_2 - c^w_1, ...] (3, m - 1);
  // for m = 3 the least-squares solution, exact in the plane.
  const Eigen::Matrix<double, 3, m - 1> C =
      pr->cw.template rightCols<m - 1>().colwise() - axes.mean;
  const Eigen::Matrix<double, m - 1, 3> Cinv =
      C.colPivHouseholderQr().solve(Eigen::Matrix3d::Identity());
  // With a_i the alphas of point i, the blocks of M^T M are sums of a_i a_i^T times
  //   (x_j, x_k): f_u^2, (x_j, z_k): f_u (u_c - u_i), (y_j, y_k): f_v^2,
  //   (y_j, z_k): f_v (v_c - v_i), (z_j, z_k): (u_c - u_i)^2 + (v_c - v_i)^2.
  Mm AA = Mm::Zero(), AAu = Mm::Zero(), AAv = Mm::Zero(), AAz = Mm::Zero();
  typename Sizes<m>::Vec a_sum = Sizes<m>::Vec::Zero();
  Eigen::Matrix<double, m, 3> aX = Eigen::Matrix<double, m, 3>::Zero();
  Eigen::Vector3d d_sum = Eigen::Vector3d::Zero();
  for (Eigen::Index i = 0; i < n; ++i) {
    const Eigen::Vector3d d = Xw.col(i) - axes.mean;
    typename Sizes<m>::Vec a;
    a.template tail<m - 1>() = Cinv * d;
    a(0) = 1.0 - a.template tail<m - 1>().sum();
    const Mm aa = a * a.transpose();
    const double du = K.cx - u(0, i), dv = K.cy - u(1, i);
    AA += aa;
    AAu += du * aa;
    AAv += dv * aa;
    AAz += (du * du + dv * dv) * aa;
    a_sum += a;
    aX += a * d.transpose();
    d_sum += d;
  }
  MtM->setZero();
  for (int j = 0; j < m; ++j) {
    for (int k = 0; k < m; ++k) {
      (*MtM)(3 * j, 3 * k) = K.fx * K.fx * AA(j, k);
      (*MtM)(3 * j + 1, 3 * k + 1) = K.fy * K.fy * AA(j, k);
      (*MtM)(3 * j, 3 * k + 2) = K.fx * AAu(j, k);
      (*MtM)(3 * k + 2, 3 * j) = K.fx * AAu(j, k);
      (*MtM)(3 * j + 1, 3 * k + 2) = K.fy * AAv(j, k);
      (*MtM)(3 * k + 2, 3 * j + 1) = K.fy * AAv(j, k);
      (*MtM)(3 * j + 2, 3 * k + 2) = AAz(j, k);
    }
  }
  pr->alpha_bar = a_sum / nd;
  pr->B = aX - pr->alpha_bar * d_sum.transpose();
}

// Betas on null vector k alone (sec. 3.3, N = 1): sum_p |S_k| |c^w_a - c^w_b| / sum_p |S_k|^2.
template <int m>
double beta_1(const Problem<m>& pr, int k) {
  double num = 0, den = 0;
  for (int p = 0; p < Sizes<m>::kPairs; ++p) {
    const double s = pr.Sp[p].col(k).norm();
    num += s * std::sqrt(pr.rho(p));
    den += s * s;
  }
  return num / den;
}

// Betas for N = 2..m by linearisation (eq. 13), as epnp::betas: the columns of L for the
// Q unknown products, all sizes fixed.
template <int m, int N>
typename Sizes<m>::Vec betas(const Problem<m>& pr) {
  using S = Sizes<m>;
  constexpr bool products_from_first = (N == 4) || (m == 3 && N == 3);
  constexpr int Q = products_from_first ? N : N * (N + 1) / 2;
  std::array<std::pair<int, int>, Q> unknowns{};
  int q = 0;
  if (products_from_first) {
    for (int l = 0; l < N; ++l) unknowns[q++] = {0, l};  // beta_11, beta_12, ..., beta_1N
  } else {
    for (int l = 0; l < N; ++l) {
      for (int k = 0; k <= l; ++k) unknowns[q++] = {k, l};  // beta_11, beta_12, beta_22, ...
    }
  }
  Eigen::Matrix<double, S::kPairs, Q> L;
  for (int c = 0; c < Q; ++c) {
    L.col(c) = pr.L.col(product_index<m>(unknowns[c].first, unknowns[c].second));
  }
  const Eigen::Matrix<double, Q, 1> bb = L.colPivHouseholderQr().solve(pr.rho);
  typename S::Vec beta = S::Vec::Zero();
  beta(0) = std::sqrt(std::abs(bb(0)));
  if (beta(0) == 0) return beta;
  auto index_of = [&](int k, int l) {
    return static_cast<int>(std::find(unknowns.begin(), unknowns.end(), std::make_pair(k, l)) -
                            unknowns.begin());
  };
  for (int l = 1; l < N; ++l) {
    if (products_from_first) {
      beta(l) = bb(l) / beta(0);  // beta_l = beta_1l / beta_1
    } else {
      // beta_l = sqrt(beta_ll) with the sign of beta_1l (beta_1 taken positive).
      beta(l) = std::copysign(std::sqrt(std::abs(bb(index_of(l, l)))), bb(index_of(0, l)));
    }
  }
  return beta;
}

// The 2m - 1 starts run Gauss-Newton side by side, one SIMD lane each, and so do the rotations
// of their 2m poses (one more for the un-refined N = N_max betas): every quantity of the
// scalar algorithm is a Lanes, and its branches are per-lane masks (select). Side by side
// they wait on one chain of divisions instead of 2m - 1 (docs/kernels.md, "EPnP lanes").
constexpr int kLanes = 8;
using Lanes = Eigen::Array<double, kLanes, 1>;
using LaneMask = Eigen::Array<bool, kLanes, 1>;
static_assert(2 * 4 <= kLanes, "the starts and poses of m = 4 must fit the lanes");

LaneMask first_lanes(int count) {
  LaneMask mask;
  for (int i = 0; i < kLanes; ++i) mask(i) = i < count;
  return mask;
}

Lanes max_abs(const Lanes* v, int size) {
  Lanes r = v[0].abs();
  for (int i = 1; i < size; ++i) r = r.max(v[i].abs());
  return r;
}

// x = A^-1 b per lane for a symmetric A (lower triangle read) by A = L D L^T; a lane is
// false where its A is not numerically positive definite (its x is then meaningless).
template <int m>
LaneMask ldlt_solve(const Lanes (&A)[m][m], const Lanes (&b)[m], Lanes (&x)[m]) {
  Lanes L[m][m], D[m], inv_D[m];
  LaneMask ok = LaneMask::Constant(true);
  for (int j = 0; j < m; ++j) {
    Lanes d = A[j][j];
    for (int k = 0; k < j; ++k) d -= L[j][k] * L[j][k] * D[k];
    ok = ok && d > 0.0;
    D[j] = d;
    inv_D[j] = 1.0 / d;
    for (int i = j + 1; i < m; ++i) {
      Lanes s = A[i][j];
      for (int k = 0; k < j; ++k) s -= L[i][k] * L[j][k] * D[k];
      L[i][j] = s * inv_D[j];
    }
  }
  Lanes y[m];
  for (int i = 0; i < m; ++i) {
    y[i] = b[i];
    for (int k = 0; k < i; ++k) y[i] -= L[i][k] * y[k];
  }
  for (int i = m - 1; i >= 0; --i) {
    x[i] = y[i] * inv_D[i];
    for (int k = i + 1; k < m; ++k) x[i] -= L[k][i] * x[k];
  }
  return ok;
}

// sum_p e_p^2 with e_p = beta^T Q_p beta - rho_p (eq. 15), per lane.
template <int m>
Lanes residuals(const Problem<m>& pr, const Lanes (&beta)[m]) {
  Lanes products[Sizes<m>::kProducts];
  for (int k = 0; k < m; ++k) {
    for (int l = k; l < m; ++l) products[product_index<m>(k, l)] = beta[k] * beta[l];
  }
  Lanes err = Lanes::Zero();
  for (int p = 0; p < Sizes<m>::kPairs; ++p) {
    Lanes e = Lanes::Constant(-pr.rho(p));
    for (int c = 0; c < Sizes<m>::kProducts; ++c) e += pr.L(p, c) * products[c];
    err += e * e;
  }
  return err;
}

// The residuals e_p and Q_p beta (half of row p of the Jacobian), per lane.
template <int m>
void residuals_and_jacobian(const Problem<m>& pr, const Lanes (&beta)[m],
                            Lanes (&Qb)[Sizes<m>::kPairs][m], Lanes (&e)[Sizes<m>::kPairs]) {
  for (int p = 0; p < Sizes<m>::kPairs; ++p) {
    e[p] = Lanes::Constant(-pr.rho(p));
    for (int k = 0; k < m; ++k) {
      Qb[p][k] = pr.Q(m * p + k, 0) * beta[0];
      for (int l = 1; l < m; ++l) Qb[p][k] += pr.Q(m * p + k, l) * beta[l];
      e[p] += beta[k] * Qb[p][k];
    }
  }
}

// Gauss-Newton on the betas (eq. 15) for the first `count` lanes of `beta`, damped as
// epnp::gauss_newton, lane by lane: Jacobian rows 2 (Q_p beta)^T; a lane stops once its
// step no longer changes its betas (kStepTolerance).
template <int m>
void gauss_newton(const Problem<m>& pr, int count, int iterations, Lanes (&beta)[m]) {
  constexpr int P = Sizes<m>::kPairs;
  Lanes Qb[P][m], e[P];
  Lanes err = residuals<m>(pr, beta);
  LaneMask active = first_lanes(count);
  Lanes mu = Lanes::Zero();
  for (int it = 0; it < iterations && active.any(); ++it) {
    residuals_and_jacobian<m>(pr, beta, Qb, e);
    Lanes JtJ[m][m], g[m];  // J^T J (lower triangle) and J^T e
    for (int k = 0; k < m; ++k) {
      g[k] = Qb[0][k] * e[0];
      for (int p = 1; p < P; ++p) g[k] += Qb[p][k] * e[p];
      g[k] *= 2.0;
      for (int l = 0; l <= k; ++l) {
        JtJ[k][l] = Qb[0][k] * Qb[0][l];
        for (int p = 1; p < P; ++p) JtJ[k][l] += Qb[p][k] * Qb[p][l];
        JtJ[k][l] *= 4.0;
      }
    }
    Lanes max_diag = JtJ[0][0];
    for (int k = 1; k < m; ++k) max_diag = max_diag.max(JtJ[k][k]);
    const Lanes max_beta = max_abs(beta, m);
    LaneMask pending = active, improved = LaneMask::Constant(false);
    LaneMask small_step = LaneMask::Constant(false);
    Lanes next[m], next_err = err;
    for (int k = 0; k < m; ++k) next[k] = beta[k];
    for (int tries = 0; tries < 8 && pending.any(); ++tries) {
      Lanes A[m][m], step[m], trial[m];
      for (int k = 0; k < m; ++k) {
        for (int l = 0; l < k; ++l) A[k][l] = JtJ[k][l];
        A[k][k] = JtJ[k][k] + mu * max_diag;
      }
      const LaneMask solved = ldlt_solve<m>(A, g, step);
      for (int k = 0; k < m; ++k) trial[k] = beta[k] - step[k];
      const Lanes trial_err = residuals<m>(pr, trial);
      const LaneMask small = solved && !(max_abs(step, m) > kStepTolerance * max_beta);
      const LaneMask better = pending && solved && trial_err.isFinite() && trial_err < err;
      for (int k = 0; k < m; ++k) next[k] = better.select(trial[k], next[k]);
      next_err = better.select(trial_err, next_err);
      improved = improved || better;
      small_step = small_step || (better && small);
      // Accepted: less damping; a step below rounding that does not help: stop (no damped
      // one will do better); otherwise more damping.
      const LaneMask more = pending && !better && !small;
      mu = better.select(mu / 10,
                         more.select((mu == 0.0).select(Lanes::Constant(1e-6), mu * 100), mu));
      pending = pending && !better && !small;
    }
    const Lanes previous = err;
    for (int k = 0; k < m; ++k) beta[k] = next[k];
    err = next_err;
    const LaneMask converged = small_step || err < 1e-30 || previous - err < 1e-15 * previous;
    active = active && improved && !converged;
  }
}

// Horn's unit quaternion for absolute orientation, per lane: tr(R^T H) = q^T N q for the
// rotation R of q, with N (4, 4) symmetric and traceless, so the best R is the eigenvector
// of N's largest eigenvalue and the best R for -H that of its smallest. The eigenvalues are
// the roots of
//   P(lambda) = lambda^4 - 2 |H|_F^2 lambda^2 - 8 det(H) lambda + det(N)
// (Theobald 2005), found by Newton from the bounds -+sqrt(3) |H|_F, where P is monotone.
// The eigenvector is a column of adj(N - lambda I) (rank one at an eigenvalue), polished
// once by its Rayleigh quotient.
struct Sym4 {
  Lanes a[4][4];  // symmetric, both triangles filled
};

Sym4 horn_N(const Lanes (&H)[3][3]) {
  // With S = H^T, S_ab = sum_i (X^w_i)_a (X^c_i)_b over the centred points (Horn 1987, eq. 4).
  const Lanes &Sxx = H[0][0], &Sxy = H[1][0], &Sxz = H[2][0];
  const Lanes &Syx = H[0][1], &Syy = H[1][1], &Syz = H[2][1];
  const Lanes &Szx = H[0][2], &Szy = H[1][2], &Szz = H[2][2];
  Sym4 N;
  N.a[0][0] = Sxx + Syy + Szz;
  N.a[1][1] = Sxx - Syy - Szz;
  N.a[2][2] = -Sxx + Syy - Szz;
  N.a[3][3] = -Sxx - Syy + Szz;
  N.a[0][1] = N.a[1][0] = Syz - Szy;
  N.a[0][2] = N.a[2][0] = Szx - Sxz;
  N.a[0][3] = N.a[3][0] = Sxy - Syx;
  N.a[1][2] = N.a[2][1] = Sxy + Syx;
  N.a[1][3] = N.a[3][1] = Szx + Sxz;
  N.a[2][3] = N.a[3][2] = Syz + Szy;
  return N;
}

// det of rows r and columns c (3 each) of A.
Lanes minor3(const Sym4& A, const int (&r)[3], const int (&c)[3]) {
  const auto& a = A.a;
  return a[r[0]][c[0]] * (a[r[1]][c[1]] * a[r[2]][c[2]] - a[r[1]][c[2]] * a[r[2]][c[1]]) -
         a[r[0]][c[1]] * (a[r[1]][c[0]] * a[r[2]][c[2]] - a[r[1]][c[2]] * a[r[2]][c[0]]) +
         a[r[0]][c[2]] * (a[r[1]][c[0]] * a[r[2]][c[1]] - a[r[1]][c[1]] * a[r[2]][c[0]]);
}

// The column of adj(N - lambda I) with the largest diagonal entry, per lane.
void adjugate_column(const Sym4& N, const Lanes& lambda, Lanes (&q)[4]) {
  static constexpr int kOthers[4][3] = {{1, 2, 3}, {0, 2, 3}, {0, 1, 3}, {0, 1, 2}};
  Sym4 A = N;
  for (int i = 0; i < 4; ++i) A.a[i][i] -= lambda;
  Lanes C[4][4];  // the cofactors, symmetric
  for (int i = 0; i < 4; ++i) {
    for (int j = i; j < 4; ++j) {
      C[i][j] = minor3(A, kOthers[i], kOthers[j]);
      if ((i + j) % 2) C[i][j] = -C[i][j];
      C[j][i] = C[i][j];
    }
  }
  Lanes best = C[0][0].abs();
  for (int j = 0; j < 4; ++j) q[j] = C[j][0];
  for (int c = 1; c < 4; ++c) {
    const LaneMask larger = C[c][c].abs() > best;
    best = larger.select(C[c][c].abs(), best);
    for (int j = 0; j < 4; ++j) q[j] = larger.select(C[j][c], q[j]);
  }
}

Lanes norm4(const Lanes (&q)[4]) {
  return (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
}

// R_plus (for H) and R_minus (for -H) per lane; a lane is false where its eigenvalue is not
// well separated (kMinQuaternionGap) or its H is not finite, and the SVD decides there.
LaneMask quaternion_rotations(const Lanes (&H)[3][3], Lanes (&R)[2][3][3]) {
  Lanes F2 = Lanes::Zero();
  for (const auto& row : H) {
    for (const Lanes& h : row) F2 += h * h;
  }
  const Sym4 N = horn_N(H);
  const Lanes det_H = H[0][0] * (H[1][1] * H[2][2] - H[1][2] * H[2][1]) -
                      H[0][1] * (H[1][0] * H[2][2] - H[1][2] * H[2][0]) +
                      H[0][2] * (H[1][0] * H[2][1] - H[1][1] * H[2][0]);
  Lanes det_N = Lanes::Zero();  // Laplace expansion along the first row
  static constexpr int kRows[3] = {1, 2, 3};
  static constexpr int kCols[4][3] = {{1, 2, 3}, {0, 2, 3}, {0, 1, 3}, {0, 1, 2}};
  for (int j = 0; j < 4; ++j) {
    const Lanes t = N.a[0][j] * minor3(N, kRows, kCols[j]);
    det_N += j % 2 ? Lanes(-t) : t;
  }
  const Lanes c2 = -2.0 * F2, c1 = -8.0 * det_H, c0 = det_N;
  Lanes lambda[2] = {(3.0 * F2).sqrt(), -(3.0 * F2).sqrt()};
  for (int it = 0; it < 100; ++it) {
    LaneMask moved = LaneMask::Constant(false);
    for (Lanes& l : lambda) {
      const Lanes l2 = l * l;
      const Lanes step = ((l2 + c2) * l2 + c1 * l + c0) / (2.0 * (2.0 * l2 + c2) * l + c1);
      l -= step;
      moved = moved || step.abs() > 1e-12 * l.abs();
    }
    if (!moved.any()) break;
  }
  const Lanes scale = F2 * F2.sqrt();  // |H|_F^3, the size of adj(N - lambda I)
  LaneMask ok = F2 > 0.0 && F2.isFinite();
  for (int s = 0; s < 2; ++s) {
    Lanes q[4];
    adjugate_column(N, lambda[s], q);
    const Lanes first = norm4(q);
    for (Lanes& qi : q) qi /= first;
    Lanes rayleigh = Lanes::Zero();
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 4; ++j) rayleigh += q[i] * N.a[i][j] * q[j];
    }
    adjugate_column(N, rayleigh, q);
    const Lanes norm = norm4(q);
    ok = ok && first > 0.0 && norm >= kMinQuaternionGap * scale;
    const Lanes w = q[0] / norm, x = q[1] / norm, y = q[2] / norm, z = q[3] / norm;
    R[s][0][0] = w * w + x * x - y * y - z * z;
    R[s][0][1] = 2.0 * (x * y - w * z);
    R[s][0][2] = 2.0 * (x * z + w * y);
    R[s][1][0] = 2.0 * (x * y + w * z);
    R[s][1][1] = w * w - x * x + y * y - z * z;
    R[s][1][2] = 2.0 * (y * z - w * x);
    R[s][2][0] = 2.0 * (x * z - w * y);
    R[s][2][1] = 2.0 * (y * z + w * x);
    R[s][2][2] = w * w - x * x - y * y + z * z;
  }
  return ok;
}

// The reference's rotations (epnp::absolute_orientation) from the SVD H = U S V^T:
// x^c: R = U diag(1, 1, det) V^T. -x^c: the SVD of -H is (-U) S V^T and det(-U V^T) = -det,
// so R = -U diag(1, 1, -det) V^T = U diag(-1, -1, det) V^T.
void svd_rotations(const Eigen::Matrix3d& H, Eigen::Matrix3d* R_plus, Eigen::Matrix3d* R_minus) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d& U = svd.matrixU();
  const Eigen::Matrix3d& V = svd.matrixV();
  const double det = (U * V.transpose()).determinant() < 0 ? -1.0 : 1.0;
  *R_plus = U * Eigen::Vector3d(1, 1, det).asDiagonal() * V.transpose();
  *R_minus = U * Eigen::Vector3d(-1, -1, det).asDiagonal() * V.transpose();
}

template <int m>
bool solve(const Intrinsics& K, const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
           const PrincipalAxes& axes, bool planar, int gn_iterations, Candidates* out) {
  using S = Sizes<m>;
  Problem<m> pr;
  typename S::MtM MtM;
  fill_MtM<m>(K, Xw, u, axes, &pr, &MtM);
  // Step 4: null space of M, as epnp::null_space.
  Eigen::Matrix<double, 3 * m, 1> lambda;
  typename S::MtM V;
  if (!symmetric_eigen<3 * m>(MtM, &lambda, &V)) return false;
  // The eigenvalues ascend, so the largest magnitude is at one end.
  const double largest = std::max(-lambda(0), lambda(3 * m - 1));
  if (!(largest > 0) || lambda(m) <= kNullEigen * largest) return false;
  pr.v = V.template leftCols<m>();
  constexpr auto pairs = control_point_pairs<m>();
  for (int p = 0; p < S::kPairs; ++p) {
    const auto [a, b] = pairs[p];
    for (int k = 0; k < m; ++k) {
      pr.Sp[p].col(k) =
          pr.v.col(k).template segment<3>(3 * a) - pr.v.col(k).template segment<3>(3 * b);
    }
    pr.Q.template middleRows<m>(m * p) = pr.Sp[p].transpose() * pr.Sp[p];
    for (int k = 0; k < m; ++k) {
      for (int l = k; l < m; ++l) {
        pr.L(p, product_index<m>(k, l)) = (k == l ? 1.0 : 2.0) * pr.Q(m * p + k, l);
      }
    }
    pr.rho(p) = (pr.cw.col(a) - pr.cw.col(b)).squaredNorm();
  }
  // Step 5, the starts of epnp.cpp's solve_with_m, lane s for start s: N = 1..m, then N = 1
  // on each v_k alone.
  constexpr int kStarts = 2 * m - 1;
  std::array<int, kStarts> start_N;
  Lanes beta[m];
  for (Lanes& b : beta) b.setZero();
  std::array<typename S::Vec, m> linearised;  // N = 1..m
  linearised[0] = S::Vec::Unit(0) * beta_1(pr, 0);
  linearised[1] = betas<m, 2>(pr);
  linearised[2] = betas<m, 3>(pr);
  if constexpr (m == 4) linearised[3] = betas<m, 4>(pr);
  for (int N = 1; N <= m; ++N) {
    for (int k = 0; k < m; ++k) beta[k](N - 1) = linearised[N - 1](k);
    start_N[N - 1] = N;
  }
  for (int k = 1; k < m; ++k) {
    beta[k](m - 1 + k) = beta_1(pr, k);
    start_N[m - 1 + k] = 1;
  }
  // Step 6. Lane kStarts keeps the un-refined N = N_max betas (see the top of this file).
  constexpr int kUnrefined = kStarts;
  for (int k = 0; k < m; ++k) beta[k](kUnrefined) = beta[k](m - 1);
  gauss_newton<m>(pr, kStarts, gn_iterations, beta);
  // Step 7 for every lane: x^c = sum_k beta_k v_k, its centroid and H.
  Lanes xc[3][m], mc[3], H[3][3];
  for (int j = 0; j < m; ++j) {
    for (int r = 0; r < 3; ++r) {
      xc[r][j] = pr.v(3 * j + r, 0) * beta[0];
      for (int k = 1; k < m; ++k) xc[r][j] += pr.v(3 * j + r, k) * beta[k];
    }
  }
  for (int r = 0; r < 3; ++r) {
    mc[r] = pr.alpha_bar(0) * xc[r][0];
    for (int j = 1; j < m; ++j) mc[r] += pr.alpha_bar(j) * xc[r][j];
    for (int c = 0; c < 3; ++c) {
      H[r][c] = pr.B(0, c) * xc[r][0];
      for (int j = 1; j < m; ++j) H[r][c] += pr.B(j, c) * xc[r][j];
    }
  }
  Lanes R[2][3][3];
  const LaneMask by_quaternion = quaternion_rotations(H, R);
  // Both signs of x^c per lane, scored, in the reference's order: per start, the un-refined
  // then the refined betas.
  auto add_poses = [&](int lane, int N) {
    for (const Lanes& b : beta) {
      if (!std::isfinite(b(lane))) return;
    }
    Eigen::Matrix3d Rl[2];
    if (by_quaternion(lane)) {
      for (int s = 0; s < 2; ++s) {
        for (int r = 0; r < 3; ++r) {
          for (int c = 0; c < 3; ++c) Rl[s](r, c) = R[s][r][c](lane);
        }
      }
    } else {
      Eigen::Matrix3d Hl;
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) Hl(r, c) = H[r][c](lane);
      }
      svd_rotations(Hl, &Rl[0], &Rl[1]);
    }
    const Eigen::Vector3d m_c(mc[0](lane), mc[1](lane), mc[2](lane));
    for (int s = 0; s < 2; ++s) {
      Candidate c;
      c.pose.R = Rl[s];
      c.pose.t = (s == 0 ? m_c : Eigen::Vector3d(-m_c)) - c.pose.R * axes.mean;
      c.N = N;
      c.planar = planar;
      evaluate(K, Xw, u, &c);
      out->push(c);
    }
  };
  for (int s = 0; s < kStarts; ++s) {
    if (start_N[s] == m) add_poses(kUnrefined, m);
    add_poses(s, start_N[s]);
  }
  return true;
}

}  // namespace

bool quaternion_rotations(const Eigen::Matrix3d& H, Eigen::Matrix3d* R_plus,
                          Eigen::Matrix3d* R_minus) {
  Lanes H_lanes[3][3], R[2][3][3];
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) H_lanes[r][c] = Lanes::Constant(H(r, c));
  }
  const bool ok = quaternion_rotations(H_lanes, R)(0);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      (*R_plus)(r, c) = R[0][r][c](0);
      (*R_minus)(r, c) = R[1][r][c](0);
    }
  }
  return ok;
}

bool solve_with_m_fast(const Intrinsics& K, const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
                       const PrincipalAxes& axes, bool planar, int gn_iterations, Candidates* out) {
  return planar ? solve<3>(K, Xw, u, axes, true, gn_iterations, out)
                : solve<4>(K, Xw, u, axes, false, gn_iterations, out);
}

}  // namespace cullnet::pose::epnp::detail
