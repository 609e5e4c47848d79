// The eigen-decomposition of a symmetric matrix whose size n is fixed at compile time, for the
// null space of M in the EPnP fast path (M^T M, 12 x 12 or 9 x 9): Householder reduction to
// tridiagonal form and the implicit QL iteration, EISPACK's tred2 and tql2 (Bowdler, Martin,
// Reinsch and Wilkinson, Handbook for Automatic Computation II) as in JAMA's public-domain
// port. Eigen's SelfAdjointEigenSolver, which the reference steps use, does the same two steps
// generically; at these sizes this one takes about two thirds of its time (docs/kernels.md,
// "EPnP null space"). Not installed.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

namespace cullnet::pose::epnp::detail {

// A = V diag(lambda) V^T with lambda ascending and V orthonormal. Returns false where the QL
// iteration does not converge (30 n iterations in all, as Eigen allows) or A is not finite.
template <int n>
bool symmetric_eigen(const Eigen::Matrix<double, n, n>& A, Eigen::Matrix<double, n, 1>* lambda,
                     Eigen::Matrix<double, n, n>* eigenvectors) {
  using Vec = Eigen::Matrix<double, n, 1>;
  Eigen::Matrix<double, n, n>& V = *eigenvectors;
  // Scaled to a largest magnitude of 1 (as Eigen does): no square in the QL step overflows.
  // (A plain loop: GCC 12 reports a false -Wuninitialized in Eigen's AVX-512 reduction of a
  // 12 x 12 matrix.)
  double scale = 0;
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      if (!std::isfinite(A(i, j))) return false;
      scale = std::max(scale, std::abs(A(i, j)));
    }
  }
  if (scale == 0) {
    lambda->setZero();
    V.setIdentity();
    return true;
  }
  V = A / scale;
  double d[n], e[n];

  // tred2: Householder reduction to tridiagonal form (diagonal d, sub-diagonal e[1..n-1]),
  // accumulating the transformations in V.
  for (int j = 0; j < n; ++j) d[j] = V(n - 1, j);
  for (int i = n - 1; i > 0; --i) {
    double row_scale = 0, h = 0;
    for (int k = 0; k < i; ++k) row_scale += std::abs(d[k]);
    if (row_scale == 0) {
      e[i] = d[i - 1];
      for (int j = 0; j < i; ++j) {
        d[j] = V(i - 1, j);
        V(i, j) = 0;
        V(j, i) = 0;
      }
    } else {
      for (int k = 0; k < i; ++k) {
        d[k] /= row_scale;
        h += d[k] * d[k];
      }
      double f = d[i - 1];
      double g = f > 0 ? -std::sqrt(h) : std::sqrt(h);
      e[i] = row_scale * g;
      h -= f * g;
      d[i - 1] = f - g;
      for (int j = 0; j < i; ++j) e[j] = 0;
      for (int j = 0; j < i; ++j) {
        f = d[j];
        V(j, i) = f;
        g = e[j] + V(j, j) * f;
        for (int k = j + 1; k <= i - 1; ++k) {
          g += V(k, j) * d[k];
          e[k] += V(k, j) * f;
        }
        e[j] = g;
      }
      f = 0;
      for (int j = 0; j < i; ++j) {
        e[j] /= h;
        f += e[j] * d[j];
      }
      const double hh = f / (h + h);
      for (int j = 0; j < i; ++j) e[j] -= hh * d[j];
      for (int j = 0; j < i; ++j) {
        f = d[j];
        g = e[j];
        for (int k = j; k <= i - 1; ++k) V(k, j) -= f * e[k] + g * d[k];
        d[j] = V(i - 1, j);
        V(i, j) = 0;
      }
    }
    d[i] = h;
  }
  for (int i = 0; i < n - 1; ++i) {
    V(n - 1, i) = V(i, i);
    V(i, i) = 1;
    const double h = d[i + 1];
    if (h != 0) {
      for (int k = 0; k <= i; ++k) d[k] = V(k, i + 1) / h;
      for (int j = 0; j <= i; ++j) {
        double g = 0;
        for (int k = 0; k <= i; ++k) g += V(k, i + 1) * V(k, j);
        for (int k = 0; k <= i; ++k) V(k, j) -= g * d[k];
      }
    }
    for (int k = 0; k <= i; ++k) V(k, i + 1) = 0;
  }
  for (int j = 0; j < n; ++j) {
    d[j] = V(n - 1, j);
    V(n - 1, j) = 0;
  }
  V(n - 1, n - 1) = 1;

  // tql2: implicit QL with Wilkinson's shift on the tridiagonal matrix, the plane rotations
  // applied to the columns of V.
  for (int i = 1; i < n; ++i) e[i - 1] = e[i];
  e[n - 1] = 0;
  constexpr double eps = std::numeric_limits<double>::epsilon();
  double f = 0, tst1 = 0;
  int iterations = 0;
  for (int l = 0; l < n; ++l) {
    tst1 = std::max(tst1, std::abs(d[l]) + std::abs(e[l]));
    int m = l;
    while (m < n - 1 && !(std::abs(e[m]) <= eps * tst1)) ++m;
    if (m > l) {
      do {
        if (++iterations > 30 * n) return false;
        double g = d[l];
        double p = (d[l + 1] - g) / (2 * e[l]);
        double r = std::sqrt(p * p + 1);  // |p| < n / eps (e[l] is not negligible)
        if (p < 0) r = -r;
        d[l] = e[l] / (p + r);
        d[l + 1] = e[l] * (p + r);
        const double dl1 = d[l + 1];
        double h = g - d[l];
        for (int i = l + 2; i < n; ++i) d[i] -= h;
        f += h;
        p = d[m];
        double c = 1, c2 = 1, c3 = 1, s = 0, s2 = 0;
        const double el1 = e[l + 1];
        for (int i = m - 1; i >= l; --i) {
          c3 = c2;
          c2 = c;
          s2 = s;
          g = c * e[i];
          h = c * p;
          r = std::sqrt(p * p + e[i] * e[i]);
          e[i + 1] = s * r;
          const double inv_r = 1 / r;
          s = e[i] * inv_r;
          c = p * inv_r;
          p = c * d[i] - s * g;
          d[i + 1] = h + s * (c * g + s * d[i]);
          const Vec vi = V.col(i), vi1 = V.col(i + 1);
          V.col(i + 1) = s * vi + c * vi1;
          V.col(i) = c * vi - s * vi1;
        }
        p = -s * s2 * c3 * el1 * e[l] / dl1;
        e[l] = s * p;
        d[l] = c * p;
      } while (std::abs(e[l]) > eps * tst1);
    }
    d[l] += f;
    e[l] = 0;
  }

  // Ascending, by selection (the columns follow).
  for (int i = 0; i < n - 1; ++i) {
    int k = i;
    for (int j = i + 1; j < n; ++j) {
      if (d[j] < d[k]) k = j;
    }
    if (k != i) {
      std::swap(d[k], d[i]);
      V.col(i).swap(V.col(k));
    }
  }
  for (int i = 0; i < n; ++i) (*lambda)(i) = d[i] * scale;
  return std::isfinite(lambda->sum());
}

}  // namespace cullnet::pose::epnp::detail
