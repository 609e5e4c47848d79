// MultiObjectEstimator: several known objects in one image (issue: several objects, "not
// found" as an answer). One forward of a multi-class KPN serves every object: per object
// its class's top-k cells, EPnP with its own mesh's keypoints, masks and patches of its own
// mesh and its own CullNet (pipeline/pose_estimator.h, steps 2-6), then "found" or "not
// found" by CullNet's calibrated confidence against a threshold.
//
// Thread safety: as PoseEstimator's, one thread at a time per instance.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "pipeline/pose_estimator.h"

namespace cullnet::pipeline {

struct ObjectModel {
  // BOP object id (results, CSV); 0: the id the KPN file records for class_id (or for the
  // object's position in the list), else that position + 1.
  int obj_id = 0;
  std::string mesh_path;        // the object's mesh
  double mesh_scale = 1.0;      // factor to metres (BOP .ply: 0.001)
  std::string cullnet_weights;  // its CullNet (the same file may serve several objects)
  std::string bias_file;        // its z bias correction; empty: none
  // The KPN class of the object: -1 takes it from the KPN file's `object_ids` (train-kpn
  // writes them), or, for files without them, the object's position in the list.
  int class_id = -1;
};

struct MultiObjectOptions {
  int k = 6;                // proposals per object
  bool use_cullnet = true;  // false: rank and threshold by the KPN confidence
  bool refine = false;      // Levenberg-Marquardt after EPnP
  // "Not found" below it (PoseEstimatorOptions::detect_by, min_confidence).
  DetectionScore detect_by = kDefaultDetectionScore;
  double min_confidence = kDefaultMinConfidence;
  ZoomOptions zoom;  // PoseEstimatorOptions::zoom, for every object
};

struct ObjectEstimate {
  int obj_id = 0;
  PoseEstimate estimate;  // found() says whether the object is reported
};

class MultiObjectEstimator {
 public:
  // Throws (naming the file or id) for a missing file, an object id the KPN does not know,
  // two models with the same id, or no models.
  MultiObjectEstimator(const std::string& kpn_weights, const std::vector<ObjectModel>& objects,
                       const MultiObjectOptions& options = {});
  ~MultiObjectEstimator();
  MultiObjectEstimator(MultiObjectEstimator&&) noexcept;
  MultiObjectEstimator& operator=(MultiObjectEstimator&&) noexcept;

  // One estimate per object, in the order of the models. The KPN's resize and forward
  // times are in the first object's timings only; each timings.total is that object's
  // share, so their sum is the image's time.
  std::vector<ObjectEstimate> estimate(const render::Image& image, const pose::Intrinsics& K);

  size_t size() const;
  PoseEstimator& object(size_t i);  // the estimator of the i-th model
  int obj_id(size_t i) const;

 private:
  std::shared_ptr<KpnProposer> kpn_;
  std::vector<PoseEstimator> objects_;
  std::vector<int> obj_ids_;
};

}  // namespace cullnet::pipeline
