// evaluate_objects (pipeline/evaluate.h): evaluate() once per object, and a summary.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <stdexcept>

#include "data/bop.h"
#include "pipeline/evaluate.h"
#include "pipeline/svg_plot.h"

namespace cullnet::pipeline {
namespace fs = std::filesystem;

namespace {

// The un-corrected row of `method` at k in a metrics.json (nullptr: none).
const nlohmann::ordered_json* find_row(const nlohmann::ordered_json& m, const std::string& method,
                                       int k) {
  for (const auto& r : m["results"])
    if (r["method"] == method && r["k"] == k && !r["bias_correction"].get<bool>()) return &r;
  return nullptr;
}

double value_or_nan(const nlohmann::ordered_json* row, const char* key) {
  return row ? (*row)[key].get<double>() : std::nan("");
}

std::string percent(double x) {
  if (!std::isfinite(x)) return "-";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f %%", 100 * x);
  return buf;
}

}  // namespace

nlohmann::ordered_json evaluate_objects(const EvalOptions& o, const std::vector<int>& object_ids,
                                        const std::vector<std::string>& cullnets) {
  std::vector<int> ids = object_ids;
  if (ids.empty()) ids = data::class_ids(data::read_bop(o.dataset, o.split));
  if (ids.empty()) throw std::invalid_argument("eval: '" + o.dataset + "' has no objects");
  if (cullnets.size() > 1 && cullnets.size() != ids.size())
    throw std::invalid_argument("eval: --cull given " + std::to_string(cullnets.size()) +
                                " times for " + std::to_string(ids.size()) +
                                " objects; give it once or once per object");
  const int kmax = *std::max_element(o.ks.begin(), o.ks.end());
  nlohmann::ordered_json out, per = nlohmann::ordered_json::array();
  std::string md =
      "| object | images | KPN argmax 2D < 5 px | CullNet top " + std::to_string(kmax) +
      " 2D < 5 px | argmax ADD(-S) < 10 % | CullNet ADD(-S) < 10 % | found | not found where "
      "absent |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n";
  double sums[6] = {0, 0, 0, 0, 0, 0};
  int counts[6] = {0, 0, 0, 0, 0, 0};
  for (size_t i = 0; i < ids.size(); ++i) {
    EvalOptions one = o;
    one.object_id = ids[i];
    one.cullnet = cullnets.empty() ? std::string() : cullnets[cullnets.size() == 1 ? 0 : i];
    one.out_dir = (fs::path(o.out_dir) / ("obj_" + std::to_string(ids[i]))).string();
    std::fprintf(stderr, "eval: object %d (%zu of %zu)\n", ids[i], i + 1, ids.size());
    const nlohmann::ordered_json m = evaluate(one);
    const auto* argmax = find_row(m, "kpn-argmax", 1);
    const auto* cull = find_row(m, "cullnet", kmax);
    const auto& det = m["detection"];
    const double found = det["images_with_object"].get<double>() > 0
                             ? det["found"].get<double>() / det["images_with_object"].get<double>()
                             : std::nan("");
    const double rejected =
        det["images_without_object"].get<double>() > 0
            ? det["not_found"].get<double>() / det["images_without_object"].get<double>()
            : std::nan("");
    const double v[6] = {value_or_nan(argmax, "acc_2d_5px"),
                         value_or_nan(cull, "acc_2d_5px"),
                         value_or_nan(argmax, "acc_add_10"),
                         value_or_nan(cull, "acc_add_10"),
                         found,
                         rejected};
    nlohmann::ordered_json row;
    row["object"] = ids[i];
    row["images"] = m["images"];
    row["argmax_acc_2d_5px"] = v[0];
    row["cullnet_acc_2d_5px"] = std::isfinite(v[1]) ? nlohmann::ordered_json(v[1]) : nullptr;
    row["argmax_acc_add_10"] = v[2];
    row["cullnet_acc_add_10"] = std::isfinite(v[3]) ? nlohmann::ordered_json(v[3]) : nullptr;
    row["found_share"] = std::isfinite(v[4]) ? nlohmann::ordered_json(v[4]) : nullptr;
    row["not_found_share"] = std::isfinite(v[5]) ? nlohmann::ordered_json(v[5]) : nullptr;
    row["report"] = "obj_" + std::to_string(ids[i]);
    per.push_back(row);
    md += "| " + std::to_string(ids[i]) + " | " + std::to_string(m["images"].get<int>());
    for (int c = 0; c < 6; ++c) {
      md += " | " + percent(v[c]);
      if (std::isfinite(v[c])) sums[c] += v[c], ++counts[c];
    }
    md += " |\n";
  }
  md += "| mean | ";
  nlohmann::ordered_json mean;
  const char* names[6] = {"argmax_acc_2d_5px",  "cullnet_acc_2d_5px", "argmax_acc_add_10",
                          "cullnet_acc_add_10", "found_share",        "not_found_share"};
  for (int c = 0; c < 6; ++c) {
    const double x = counts[c] ? sums[c] / counts[c] : std::nan("");
    mean[names[c]] = std::isfinite(x) ? nlohmann::ordered_json(x) : nullptr;
    md += " | " + percent(x);
  }
  md += " |\n\nEach object's full report is in obj_<id>/ (metrics.md, index.html).\n";
  out["dataset"] = o.dataset;
  out["split"] = o.split;
  out["k"] = kmax;
  out["min_confidence"] = o.min_confidence;
  out["objects"] = per;
  out["mean"] = mean;
  fs::create_directories(o.out_dir);
  write_text_file((fs::path(o.out_dir) / "metrics.md").string(), "# Per object\n\n" + md);
  write_text_file((fs::path(o.out_dir) / "metrics.json").string(), out.dump(2) + "\n");
  return out;
}

}  // namespace cullnet::pipeline
