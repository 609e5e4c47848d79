// The results of one estimate (pipeline/pose_estimator.h): pose hypotheses, the timings of
// the pipeline's stages, and the ranked estimate with its "not found" decision.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <vector>

#include "pose/camera.h"

namespace cullnet::pipeline {

// Which score decides "not found" (pipeline/pose_estimator.h, step 6).
enum class DetectionScore {
  kKpn,      // the KPN's confidence of its most confident cell of the object's class
  kCullNet,  // CullNet's calibrated confidence of the chosen pose (the KPN's without CullNet)
};

// The defaults, measured on held-out images of which half lack the object
// (docs/accuracy.md, "Not found"): the KPN's confidence separated present from absent far
// better than CullNet's, whose training never shows an image without the object.
inline constexpr DetectionScore kDefaultDetectionScore = DetectionScore::kKpn;
inline constexpr double kDefaultMinConfidence = 0.625;

struct PoseHypothesis {
  pose::Pose pose;            // model -> camera, metres (bias correction applied if set)
  bool valid = false;         // EPnP gave a pose
  double kpn_confidence = 0;  // the KPN cell's sigmoid confidence
  double cullnet_confidence = std::numeric_limits<double>::quiet_NaN();  // NaN: not scored
  Eigen::Matrix2Xd keypoints;                                            // (2, 9) in image pixels
  int scale = 0;            // KPN output 0 (S/32), 1 (S/16), 2 (S/8)
  int row = 0, col = 0;     // the proposing cell
  bool zoomed = false;      // from the zoom pass: the cell is one of the window's grid
  bool mask_empty = false;  // the pose's mask missed the image (patch is blank)
};

// Milliseconds per stage of the last estimate(). With several objects in one image
// (pipeline/multi_object_estimator.h) the shared stages (resize, kpn) are counted in the
// first object's estimate only.
struct EstimateTimings {
  double resize = 0, kpn = 0, decode = 0, epnp = 0, masks = 0, patches = 0, cullnet = 0;
  double total = 0;
};

struct PoseEstimate {
  std::vector<PoseHypothesis> hypotheses;  // ranked, best first
  EstimateTimings timings;
  // The score that decides "not found" (PoseEstimatorOptions::detect_by; NaN without a
  // valid pose), and whether it is below PoseEstimatorOptions::min_confidence: then the
  // object is taken to be absent. The hypotheses are still there, ranked.
  double detection_score = std::numeric_limits<double>::quiet_NaN();
  bool below_threshold = false;
  // The object is reported: a valid best pose whose score reaches the threshold.
  bool found() const { return !hypotheses.empty() && hypotheses.front().valid && !below_threshold; }
  // The best pose exists (valid), whether or not it reaches the threshold.
  bool has_pose() const { return !hypotheses.empty() && hypotheses.front().valid; }
  const PoseHypothesis& best() const { return hypotheses.front(); }
};

}  // namespace cullnet::pipeline
