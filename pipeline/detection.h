// Detection: whether the object is reported where it is and "not found" where it is not
// (pipeline/multi_object_estimator.h). Each image gives the score of the pose a user would
// get (CullNet's calibrated confidence of its pick, or the KPN's confidence of its argmax;
// NaN when no pose was made); the object is reported when the score reaches the threshold.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace cullnet::pipeline {

struct DetectionSummary {
  double threshold = 0;
  size_t present = 0, present_found = 0;   // images with the object; of them, reported
  size_t absent = 0, absent_rejected = 0;  // images without it; of them, "not found"
  // The threshold with the highest balanced accuracy (the mean of the two shares) on these
  // scores, the lowest of equals; only when both sets are non-empty.
  bool has_best = false;
  double best_threshold = 0, best_balanced_accuracy = 0;
  double found_share() const { return present ? double(present_found) / double(present) : 0; }
  double rejected_share() const { return absent ? double(absent_rejected) / double(absent) : 0; }
};

// `present`, `absent`: one score per image (NaN: no pose, never reported).
DetectionSummary summarize_detection(const std::vector<double>& present,
                                     const std::vector<double>& absent, double threshold);

nlohmann::ordered_json detection_json(const DetectionSummary& d);
// The report's section: "## Detection" with the shares at the threshold and the best one.
std::string detection_markdown(const DetectionSummary& d, const std::string& score_name);

}  // namespace cullnet::pipeline
