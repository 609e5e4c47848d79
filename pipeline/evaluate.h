// `cullnet eval` and `cullnet bias`: accuracy of the three selection methods of the paper's
// ablation on a BOP split, and the bias-correction offset from the training split.
//
// Methods, for each k in a list (paper: up to 64):
//   argmax    the KPN's most confident proposal (k plays no role),
//   cullnet   the top-k proposal with the highest CullNet score,
//   ransac    RANSAC PnP over the keypoints of the top-k proposals (pipeline/ransac_pnp.h),
// each with and without the bias correction of t_z. Metrics (pose/metrics.h): 2D
// reprojection error < 5 px, ADD (ADD-S for symmetric objects) < 10 % of the diameter,
// 5 cm 5 deg; accuracy-vs-threshold curves. Also the paper's Figure 1: KPN and CullNet
// confidence of every top-k proposal against its true calibrated confidence (eq. 2-3), with
// Pearson and Spearman correlations.
//
// Images of the split without the object count for detection only (pipeline/detection.h):
// with --max-images, at most that many of them. "detection" in metrics.json and its
// section in metrics.md give, at min_confidence, the share of images with the object
// where it is reported and of those without it where it is not, and the threshold that
// separates the two best on this split. What the reader
// repaired and skipped (data::ReadSummary) goes to stderr as one line, to metrics.json's
// "data" entry and to the end of metrics.md.
//
// Files written to out_dir: metrics.json, metrics.md (the table), curve_2d.svg,
// curve_add.svg, confidence_scatter.svg, learning_<log>.svg per training log given (the
// raw loss and its moving average), index.html (one page with all of it),
// overlays/ (the first `overlays` test images: estimate green, ground truth blue) and
// results.csv: per image the pose a PoseEstimator user gets (CullNet's pick over the
// largest k, else the KPN's argmax; bias applied when given) in the BOP challenge's
// format (pipeline/bop_csv.h), for the BOP toolkit to score; images without BOP ids
// (LINEMOD's layout) or without a pose are left out.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/pose_hypothesis.h"
#include "pipeline/ransac_pnp.h"
#include "pipeline/zoom_window.h"
#include "pose/bias_correction.h"

namespace cullnet::pipeline {

struct EvalOptions {
  std::string dataset, split = "test", kpn, cullnet;  // cullnet may be empty: no CullNet rows
  int object_id = 0;                                  // 0: the first object
  std::string bias_file;                              // empty: no bias-corrected rows
  std::vector<int> ks = {1, 6};
  std::string out_dir;
  RansacOptions ransac;
  std::vector<std::string> learning_curves;  // JSONL logs of train-kpn / train-cull
  int max_images = -1;                       // < 0: all (with and without the object each)
  // Detection (pipeline/detection.h): the score and threshold of PoseEstimatorOptions.
  DetectionScore detect_by = kDefaultDetectionScore;
  double min_confidence = kDefaultMinConfidence;
  int overlays = 4;
  bool progress = true;
  ZoomOptions zoom;  // the zoom pass (pipeline/zoom_window.h); fill 0: off
};

// Runs the evaluation, writes the files and returns metrics.json's content.
nlohmann::ordered_json evaluate(const EvalOptions& options);

// Several objects of one split (one KPN for all; `cullnets`: none, one for all, or one per
// object, in the order of `object_ids`; empty object_ids: every object of the dataset):
// evaluate() per object into out_dir/obj_<id>/, then out_dir/metrics.md and metrics.json
// with one row per object and their mean (images, the KPN argmax's and CullNet's 2D < 5 px
// and ADD(-S) < 10 % at the largest k, and the detection shares). Throws
// std::invalid_argument for a cullnets count that fits neither.
nlohmann::ordered_json evaluate_objects(const EvalOptions& options,
                                        const std::vector<int>& object_ids,
                                        const std::vector<std::string>& cullnets);

struct BiasOptions {
  std::string dataset, split = "train", kpn, cullnet;  // cullnet empty: KPN argmax poses
  int object_id = 0;
  int k = 6;
  int bins = 400;
  std::string out;  // the bias JSON file (pose/bias_correction.h)
  int max_images = -1;
  bool progress = true;  // progress bar on stderr
  bool force = false;    // apply the fitted offset even when check_z_bias refuses it
  ZoomOptions zoom;      // PoseEstimatorOptions::zoom, as eval and infer will run
};

// Fits the z offset on the split's images (pose::fit_z_bias), decides whether it is applied
// (pose::check_z_bias: a refusal writes offset 0 and its reason, and warns on stderr) and
// writes the file; returns what was written.
pose::BiasCorrection compute_bias(const BiasOptions& options);

}  // namespace cullnet::pipeline
