#include "pipeline/detection.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace cullnet::pipeline {
namespace {

size_t reaching(const std::vector<double>& scores, double t) {
  size_t n = 0;
  for (double s : scores) n += s >= t ? 1 : 0;  // NaN never reaches
  return n;
}

}  // namespace

DetectionSummary summarize_detection(const std::vector<double>& present,
                                     const std::vector<double>& absent, double threshold) {
  DetectionSummary d;
  d.threshold = threshold;
  d.present = present.size(), d.absent = absent.size();
  d.present_found = reaching(present, threshold);
  d.absent_rejected = absent.size() - reaching(absent, threshold);
  if (present.empty() || absent.empty()) return d;
  // Candidates: every finite score (reported from it on), and above the largest (nothing
  // reported).
  std::vector<double> cands;
  for (const auto* v : {&present, &absent})
    for (double s : *v)
      if (std::isfinite(s)) cands.push_back(s);
  std::sort(cands.begin(), cands.end());
  cands.erase(std::unique(cands.begin(), cands.end()), cands.end());
  cands.push_back(cands.empty() ? 1.0 : std::nextafter(cands.back(), HUGE_VAL));
  d.has_best = true;
  d.best_balanced_accuracy = -1;
  for (double t : cands) {
    const double found = double(reaching(present, t)) / double(present.size());
    const double rejected = 1.0 - double(reaching(absent, t)) / double(absent.size());
    const double bacc = 0.5 * (found + rejected);
    if (bacc > d.best_balanced_accuracy) d.best_balanced_accuracy = bacc, d.best_threshold = t;
  }
  return d;
}

nlohmann::ordered_json detection_json(const DetectionSummary& d) {
  nlohmann::ordered_json j;
  j["threshold"] = d.threshold;
  j["images_with_object"] = d.present;
  j["found"] = d.present_found;
  j["images_without_object"] = d.absent;
  j["not_found"] = d.absent_rejected;
  if (d.has_best) {
    j["best_threshold"] = d.best_threshold;
    j["best_balanced_accuracy"] = d.best_balanced_accuracy;
  }
  return j;
}

std::string detection_markdown(const DetectionSummary& d, const std::string& score_name) {
  char buf[768];
  std::snprintf(buf, sizeof buf,
                "\n## Detection (reported when %s >= %.3g)\n\n"
                "| images | with the object | found | without it | reported not found |\n"
                "| --- | --- | --- | --- | --- |\n"
                "| %zu | %zu | %zu (%.1f %%) | %zu | %zu (%.1f %%) |\n",
                score_name.c_str(), d.threshold, d.present + d.absent, d.present, d.present_found,
                100 * d.found_share(), d.absent, d.absent_rejected, 100 * d.rejected_share());
  std::string md = buf;
  if (d.has_best) {
    std::snprintf(buf, sizeof buf,
                  "\nOn these images the threshold %.3g separates best: balanced accuracy "
                  "%.1f %% (the mean of the two shares).\n",
                  d.best_threshold, 100 * d.best_balanced_accuracy);
    md += buf;
  } else if (d.absent == 0) {
    md += "\nThe split has no image without the object, so only the found share is measured.\n";
  }
  return md;
}

}  // namespace cullnet::pipeline
