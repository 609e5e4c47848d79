// RANSAC around EPnP: the paper's third selection method (the ablation's "RANSAC PnP over
// the keypoints of the top-k proposals"). All k proposals' keypoints are pooled as
// 2D-3D correspondences (keypoint j of every proposal pairs with model keypoint j); random
// minimal sets give EPnP hypotheses, the one with most inliers (reprojection error below a
// threshold) is re-estimated on its inliers.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "pose/camera.h"
#include "pose/epnp.h"

namespace cullnet::pipeline {

struct RansacOptions {
  int iterations = 100;
  int sample_size = 6;            // >= 4; EPnP is stabler with a few more than 4 points
  double inlier_threshold = 8.0;  // pixels
  uint64_t seed = 1;              // the same seed and input give the same pose
  bool refine = true;             // LM refinement of the final pose on the inliers
};

struct RansacResult {
  pose::PnPResult pnp;       // pnp.ok false when no hypothesis was found
  std::vector<int> inliers;  // indices into the pooled correspondences
  int hypotheses = 0;        // successful EPnP calls
};

// Xw: (3, m) pooled model points, u: (2, m) their pixels (m >= 4).
RansacResult ransac_pnp(const pose::Intrinsics& K, const Eigen::Matrix3Xd& Xw,
                        const Eigen::Matrix2Xd& u, const RansacOptions& options = {});

// Pools the keypoints of several proposals: model keypoints (3, n) and a list of (2, n)
// predicted keypoints -> (3, n k) and (2, n k).
void pool_correspondences(const Eigen::Matrix3Xd& model_keypoints,
                          const std::vector<Eigen::Matrix2Xd>& proposals, Eigen::Matrix3Xd& Xw,
                          Eigen::Matrix2Xd& u);

}  // namespace cullnet::pipeline
