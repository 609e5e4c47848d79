// `cullnet infer`: pose estimates of images as JSON, and overlay images for people.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/multi_object_estimator.h"

namespace cullnet::pipeline {

struct InferOptions {
  std::string kpn;
  std::vector<ObjectModel> objects;  // one KPN forward per image serves all of them
  std::string camera;                // "fx,fy,cx,cy"
  int k = 6;
  bool use_cullnet = true;
  // "Not found" below it (PoseEstimatorOptions::detect_by, min_confidence).
  DetectionScore detect_by = kDefaultDetectionScore;
  double min_confidence = kDefaultMinConfidence;
  ZoomOptions zoom;         // PoseEstimatorOptions::zoom
  std::string overlay_dir;  // empty: no overlays
  std::string out_dir;      // empty: no per-image JSON files
  std::string csv;          // empty: no BOP results file (pipeline/bop_csv.h)
  std::vector<std::string> images;
};

// The estimate of one image: the chosen pose (R row-major 3x3, t in metres), its
// calibrated confidence (CullNet's score, or the KPN confidence with use_cullnet off) and
// its detection score, whether it is reported ("found": the detection score reaches the
// threshold; "pose" is there whenever one was made), every candidate with both
// confidences, and the latency breakdown in milliseconds.
nlohmann::ordered_json estimate_to_json(const std::string& image, const PoseEstimate& e,
                                        bool use_cullnet);

// A copy of the image with the chosen pose's projected 3D box (green) and its confidence
// as text, `truth` (optional) in blue, the other candidates in grey when `others` is set,
// and a legend along the bottom naming each colour drawn.
render::Image draw_estimate(const render::Image& image, const pose::Intrinsics& K,
                            const Eigen::Matrix3Xd& model_keypoints, const PoseEstimate& e,
                            bool use_cullnet, const pose::Pose* truth = nullptr,
                            bool others = false);

// The BOP ids of an image path: <scene>/rgb/<image>.png with numeric names (BOP's layout)
// gives those numbers; any other path gives scene 0 and image `index`.
std::pair<int, int> bop_ids_of_path(const std::string& path, int index);

// Runs the whole command: checks every image exists before loading networks; throws
// std::invalid_argument naming a missing image or a bad camera string. Returns the JSON
// array of all images (also written per image under out_dir as <stem>.json, and each pose
// made, found or not, as one line of `csv` with its score, which the BOP toolkit ranks by;
// ids from bop_ids_of_path, time the image's total). With one
// object an image's entry is estimate_to_json's plus "obj_id"; with several it is
// {"image", "objects": [estimate_to_json's without "image", plus "obj_id"], "total_ms"}.
// The overlay draws each found object's box (a colour per object, named in the legend).
nlohmann::ordered_json run_infer(const InferOptions& options);

}  // namespace cullnet::pipeline
