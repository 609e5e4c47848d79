// The confidence function of CullNet (Gupta, Petersson, Hartley 2019), after YOLO-6D.
//
// eq. 1:   c(x) = (exp(alpha (1 - D(x) / d_th)) - 1) / (exp(alpha) - 1)   if D(x) < d_th,
//          c(x) = 0                                                        otherwise,
// with D(x) the image distance (pixels) between a predicted and a ground-truth 2D point;
// alpha = 2 and d_th = 30 px by default. c(0) = 1 and c falls to 0 at d_th.
// The confidence of a keypoint set is the mean of c over its n keypoints.
// eq. 2-3 (calibrated confidence): the mean of c over the 2D projections of ALL mesh vertices
// under a proposed pose and the ground-truth pose.
#pragma once

#include <Eigen/Core>

#include "pose/camera.h"

namespace cullnet::pose {

struct ConfidenceParams {
  double alpha = 2.0;  // sharpness
  double d_th = 30.0;  // distance threshold in pixels
};

// eq. 1 for one distance D >= 0 (pixels). Throws std::invalid_argument if alpha <= 0 or d_th <= 0.
double confidence(double D, const ConfidenceParams& params = {});

// Mean of eq. 1 over the columns of two (2, n) pixel arrays (n > 0, equal sizes, else throws).
double keypoint_confidence(const Eigen::Matrix2Xd& predicted, const Eigen::Matrix2Xd& truth,
                           const ConfidenceParams& params = {});

// eq. 2-3: mean of c over the projections of the (3, V) model vertices under `proposed` and
// `truth`. A vertex at z <= 0 under either pose contributes 0.
double calibrated_confidence(const Intrinsics& K, const Eigen::Matrix3Xd& vertices,
                             const Pose& proposed, const Pose& truth,
                             const ConfidenceParams& params = {});

}  // namespace cullnet::pose
