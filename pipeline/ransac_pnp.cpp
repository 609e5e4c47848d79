#include "pipeline/ransac_pnp.h"

#include <algorithm>
#include <stdexcept>
#include <string>

#include "data/random.h"

namespace cullnet::pipeline {
namespace {

// Pixel distance of correspondence i under pose (infinite behind the camera).
double residual(const pose::Intrinsics& K, const pose::Pose& P, const Eigen::Vector3d& X,
                const Eigen::Vector2d& u) {
  const Eigen::Vector3d Xc = P.R * X + P.t;
  if (!(Xc.z() > 0)) return std::numeric_limits<double>::infinity();
  return (pose::project(K, P, X) - u).norm();
}

std::vector<int> inliers_of(const pose::Intrinsics& K, const pose::Pose& P,
                            const Eigen::Matrix3Xd& Xw, const Eigen::Matrix2Xd& u,
                            double threshold) {
  std::vector<int> in;
  for (int i = 0; i < Xw.cols(); ++i)
    if (residual(K, P, Xw.col(i), u.col(i)) < threshold) in.push_back(i);
  return in;
}

}  // namespace

void pool_correspondences(const Eigen::Matrix3Xd& model_keypoints,
                          const std::vector<Eigen::Matrix2Xd>& proposals, Eigen::Matrix3Xd& Xw,
                          Eigen::Matrix2Xd& u) {
  const Eigen::Index n = model_keypoints.cols();
  Xw.resize(3, n * static_cast<Eigen::Index>(proposals.size()));
  u.resize(2, Xw.cols());
  for (size_t p = 0; p < proposals.size(); ++p) {
    if (proposals[p].cols() != n)
      throw std::invalid_argument("pool_correspondences: proposal " + std::to_string(p) + " has " +
                                  std::to_string(proposals[p].cols()) + " keypoints, the model " +
                                  std::to_string(n));
    const Eigen::Index o = static_cast<Eigen::Index>(p) * n;
    Xw.middleCols(o, n) = model_keypoints;
    u.middleCols(o, n) = proposals[p];
  }
}

RansacResult ransac_pnp(const pose::Intrinsics& K, const Eigen::Matrix3Xd& Xw,
                        const Eigen::Matrix2Xd& u, const RansacOptions& options) {
  if (Xw.cols() != u.cols())
    throw std::invalid_argument("ransac_pnp: " + std::to_string(Xw.cols()) + " 3D and " +
                                std::to_string(u.cols()) + " 2D points");
  if (options.sample_size < 4 || options.iterations < 1)
    throw std::invalid_argument("ransac_pnp: sample_size must be >= 4 and iterations >= 1");
  RansacResult best;
  const int m = static_cast<int>(Xw.cols());
  if (m < 4) {
    best.pnp.reason = "fewer than 4 correspondences";
    return best;
  }
  const int s = std::min(options.sample_size, m);
  data::Rng rng(data::mix_seed(options.seed, static_cast<uint64_t>(m)));
  std::vector<int> index(static_cast<size_t>(m));
  Eigen::Matrix3Xd Xs(3, s);
  Eigen::Matrix2Xd us(2, s);
  size_t best_count = 0;
  double best_error = std::numeric_limits<double>::infinity();
  pose::Pose best_pose;
  for (int it = 0; it < options.iterations; ++it) {
    // Partial Fisher-Yates: the first s entries are a uniform sample without replacement.
    for (int i = 0; i < m; ++i) index[static_cast<size_t>(i)] = i;
    for (int i = 0; i < s; ++i) {
      const int j = i + static_cast<int>(rng.below(static_cast<uint64_t>(m - i)));
      std::swap(index[static_cast<size_t>(i)], index[static_cast<size_t>(j)]);
      Xs.col(i) = Xw.col(index[static_cast<size_t>(i)]);
      us.col(i) = u.col(index[static_cast<size_t>(i)]);
    }
    const pose::PnPResult h = pose::solve_epnp(K, Xs, us);
    if (!h.ok) continue;
    ++best.hypotheses;
    const std::vector<int> in = inliers_of(K, h.pose, Xw, u, options.inlier_threshold);
    double err = 0;
    for (int i : in) err += residual(K, h.pose, Xw.col(i), u.col(i));
    if (!in.empty()) err /= static_cast<double>(in.size());
    if (in.size() > best_count || (in.size() == best_count && err < best_error)) {
      best_count = in.size();
      best_error = err;
      best_pose = h.pose;
      best.inliers = in;
    }
  }
  if (best.hypotheses == 0) {
    best.pnp.reason = "no minimal sample gave an EPnP pose";
    return best;
  }
  // Re-estimate on the inliers (when there are enough), else keep the best hypothesis.
  best.pnp.ok = true;
  best.pnp.pose = best_pose;
  best.pnp.reprojection_error = best_error;
  if (best.inliers.size() >= 4) {
    Eigen::Matrix3Xd Xi(3, static_cast<Eigen::Index>(best.inliers.size()));
    Eigen::Matrix2Xd ui(2, Xi.cols());
    for (size_t i = 0; i < best.inliers.size(); ++i) {
      Xi.col(static_cast<Eigen::Index>(i)) = Xw.col(best.inliers[i]);
      ui.col(static_cast<Eigen::Index>(i)) = u.col(best.inliers[i]);
    }
    pose::EPnPOptions eo;
    eo.refine = options.refine;
    const pose::PnPResult fit = pose::solve_epnp(K, Xi, ui, eo);
    if (fit.ok && fit.reprojection_error <= best_error + 1e-9) best.pnp = fit;
  }
  return best;
}

}  // namespace cullnet::pipeline
