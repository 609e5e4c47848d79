// KpnProposer: steps 1-2 of the pipeline (pipeline/pose_estimator.h) -- the KPN forward
// on one image, then, per object, the top-k cells of its class, their keypoints in image
// pixels and the EPnP pose of each. One forward serves every object a multi-class KPN
// knows (pipeline/multi_object_estimator.h); estimators share one proposer by pointer.
//
// Thread safety: as PoseEstimator's, one thread at a time per instance.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "pipeline/pose_hypothesis.h"
#include "render/image.h"

namespace cullnet::pipeline {

// A window of an image in pixel-edge coordinates: [x0, x0 + width) x [y0, y0 + height), the
// image itself being [0, W) x [0, H). It may reach beyond the image; the KPN input is grey
// there (127, the fill of training's shifted-in pixels, data/augment.h).
struct ImageWindow {
  double x0 = 0, y0 = 0, width = 0, height = 0;
};

class KpnProposer {
 public:
  // kpn_weights: a file written by train-kpn. Throws (naming the file) when it is missing,
  // holds another network or a KPN with other than 9 keypoints.
  explicit KpnProposer(const std::string& kpn_weights);
  ~KpnProposer();
  KpnProposer(KpnProposer&&) noexcept;
  KpnProposer& operator=(KpnProposer&&) noexcept;

  // Step 1: the image resized to the network input (pixel centres aligned) and the KPN
  // forward. The outputs stay until the next run(). Throws std::invalid_argument for an
  // empty or non-RGB image.
  void run(const render::Image& image, EstimateTimings* timings = nullptr);
  // Step 2 on the last run's outputs: the top `k` cells whose class is `class_id` (every
  // cell with a one-class KPN), ranked by KPN confidence, their 9 keypoints mapped to image
  // pixels and EPnP (with Levenberg-Marquardt when `refine`) against the object's (3, 9)
  // model keypoints. Throws std::logic_error before the first run().
  std::vector<PoseHypothesis> hypotheses(const pose::Intrinsics& K, int k, int class_id,
                                         const Eigen::Matrix3Xd& model_keypoints, bool refine,
                                         EstimateTimings* timings = nullptr) const;
  // Steps 1-2 on a window of the image (the zoom pass, pipeline/zoom_window.h): the window
  // resized to the network input, the KPN forward, and the top `k` cells' keypoints mapped
  // back to image pixels, then EPnP, as hypotheses() (the hypotheses have `zoomed` set).
  // The outputs of the last run() stay what hypotheses() decodes, so estimators sharing
  // this proposer are not disturbed. Throws std::invalid_argument for an empty or non-RGB
  // image or a window without a positive, finite size.
  std::vector<PoseHypothesis> window_hypotheses(const render::Image& image,
                                                const ImageWindow& window,
                                                const pose::Intrinsics& K, int k, int class_id,
                                                const Eigen::Matrix3Xd& model_keypoints,
                                                bool refine, EstimateTimings* timings = nullptr);

  int classes() const;
  int64_t input_size() const;  // S: the KPN's grids are S/32, S/16, S/8
  // The BOP object id of each class, from the file (metadata `object_ids`, written by
  // train-kpn); empty for files without it.
  const std::vector<int>& object_ids() const;
  // The class of BOP object `obj_id`: 0 for a one-class KPN (whatever its recorded id);
  // else its position in object_ids(), or without recorded ids `fallback` (checked against
  // classes()). Throws std::invalid_argument naming the ids the file knows when obj_id is
  // not among them.
  int class_of(int obj_id, int fallback) const;
  // The zoom pass's share the file records (metadata `zoom_fill`, written by train-kpn:
  // the median box share of its training images, pipeline/zoom_window.h); 0 for a file
  // without it. The constructor throws (naming the file and value) for a value outside
  // (0, 1].
  double trained_zoom_fill() const;
  const std::string& path() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cullnet::pipeline
