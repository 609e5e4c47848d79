#include "pipeline/infer.h"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "pipeline/bop_csv.h"
#include "pipeline/multi_object_estimator.h"
#include "pipeline/svg_plot.h"
#include "render/overlay.h"

namespace cullnet::pipeline {
namespace fs = std::filesystem;

namespace {

nlohmann::ordered_json pose_json(const pose::Pose& p) {
  nlohmann::ordered_json j;
  j["R"] = {{p.R(0, 0), p.R(0, 1), p.R(0, 2)},
            {p.R(1, 0), p.R(1, 1), p.R(1, 2)},
            {p.R(2, 0), p.R(2, 1), p.R(2, 2)}};
  j["t"] = {p.t.x(), p.t.y(), p.t.z()};
  return j;
}

// JSON has no NaN: unscored confidences are null.
nlohmann::ordered_json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr);
}

// A BOP id: 1-6 decimal digits.
int bop_id(const std::string& name) {
  if (name.empty() || name.size() > 6) return -1;
  for (char c : name)
    if (c < '0' || c > '9') return -1;
  return std::stoi(name);
}

}  // namespace

std::pair<int, int> bop_ids_of_path(const std::string& path, int index) {
  const fs::path p(path);
  const int im = bop_id(p.stem().string());
  const fs::path folder = p.parent_path();
  const int scene = bop_id(folder.parent_path().filename().string());
  if (im >= 0 && scene >= 0 && folder.filename() == "rgb") return {scene, im};
  return {0, index};
}

nlohmann::ordered_json estimate_to_json(const std::string& image, const PoseEstimate& e,
                                        bool use_cullnet) {
  nlohmann::ordered_json j;
  j["image"] = image;
  j["found"] = e.found();
  if (e.has_pose()) {  // also below the threshold: "found" says whether it is reported
    const PoseHypothesis& b = e.best();
    j["pose"] = pose_json(b.pose);
    j["confidence"] = number_or_null(use_cullnet ? b.cullnet_confidence : b.kpn_confidence);
    j["selected_by"] = use_cullnet ? "cullnet" : "kpn";
    j["detection_score"] = number_or_null(e.detection_score);
  }
  nlohmann::ordered_json cands = nlohmann::ordered_json::array();
  for (const PoseHypothesis& h : e.hypotheses) {
    nlohmann::ordered_json c;
    c["valid"] = h.valid;
    if (h.valid) c["pose"] = pose_json(h.pose);
    c["kpn_confidence"] = h.kpn_confidence;
    c["cullnet_confidence"] = number_or_null(h.cullnet_confidence);
    c["scale"] = h.scale;
    c["cell"] = {h.row, h.col};
    cands.push_back(c);
  }
  j["candidates"] = cands;
  const EstimateTimings& t = e.timings;
  j["timings_ms"] = {{"resize", t.resize},   {"kpn", t.kpn},     {"decode", t.decode},
                     {"epnp", t.epnp},       {"masks", t.masks}, {"patches", t.patches},
                     {"cullnet", t.cullnet}, {"total", t.total}};
  return j;
}

render::Image draw_estimate(const render::Image& image, const pose::Intrinsics& K,
                            const Eigen::Matrix3Xd& model_keypoints, const PoseEstimate& e,
                            bool use_cullnet, const pose::Pose* truth, bool others) {
  render::Image out = image;
  if (others)
    for (size_t i = e.hypotheses.size(); i-- > 1;)
      if (e.hypotheses[i].valid)
        render::draw_box(out, pose::project(K, e.hypotheses[i].pose, model_keypoints),
                         {150, 150, 150});
  if (truth) render::draw_box(out, pose::project(K, *truth, model_keypoints), {40, 90, 255}, 2);
  if (e.found()) {
    const PoseHypothesis& b = e.best();
    render::draw_box(out, pose::project(K, b.pose, model_keypoints), {40, 230, 40}, 2);
    const double c = use_cullnet ? b.cullnet_confidence : b.kpn_confidence;
    char text[48];
    std::snprintf(text, sizeof text, "%s %.2f", use_cullnet ? "CULLNET" : "KPN",
                  std::isfinite(c) ? c : 0.0);
    render::draw_text(out, 4, 4, text, {255, 255, 0}, 2);
  }
  // The legend: one word per colour drawn, from the bottom-left corner (5x7 font, 6 px a
  // character).
  std::vector<std::pair<std::string, render::Rgb>> legend;
  if (e.found()) legend.push_back({"ESTIMATE", {40, 230, 40}});
  if (truth) legend.push_back({"TRUTH", {40, 90, 255}});
  if (others && e.hypotheses.size() > 1) legend.push_back({"OTHER PROPOSALS", {150, 150, 150}});
  int x = 4;
  for (const auto& [word, color] : legend) {
    render::draw_text(out, x, out.height - 11, word, color);
    x += 6 * static_cast<int>(word.size() + 2);
  }
  return out;
}

namespace {

// The box colour of the i-th object of an overlay (the first is draw_estimate's green).
render::Rgb object_colour(size_t i) {
  static const render::Rgb colours[] = {{40, 230, 40},  {255, 120, 40}, {230, 40, 230},
                                        {40, 230, 230}, {255, 230, 40}, {160, 90, 255}};
  return colours[i % (sizeof colours / sizeof colours[0])];
}

// Several objects on one overlay: each found object's box and "<obj_id> <score>" in its
// colour, one line per object from the top-left corner.
render::Image draw_objects(const render::Image& image, const pose::Intrinsics& K,
                           MultiObjectEstimator& est, const std::vector<ObjectEstimate>& all,
                           bool use_cullnet) {
  render::Image out = image;
  int y = 4;
  for (size_t i = 0; i < all.size(); ++i) {
    const PoseEstimate& e = all[i].estimate;
    char text[64];
    if (e.found()) {
      render::draw_box(out, pose::project(K, e.best().pose, est.object(i).model_keypoints()),
                       object_colour(i), 2);
      const double c = use_cullnet ? e.best().cullnet_confidence : e.best().kpn_confidence;
      std::snprintf(text, sizeof text, "OBJ %d %.2f", all[i].obj_id, std::isfinite(c) ? c : 0.0);
    } else {
      std::snprintf(text, sizeof text, "OBJ %d NOT FOUND", all[i].obj_id);
    }
    render::draw_text(out, 4, y, text, object_colour(i), 2);
    y += 18;
  }
  return out;
}

}  // namespace

nlohmann::ordered_json run_infer(const InferOptions& o) {
  const pose::Intrinsics K = parse_intrinsics(o.camera);
  if (o.images.empty()) throw std::invalid_argument("infer: no images given");
  if (o.objects.empty()) throw std::invalid_argument("infer: no object (--mesh) given");
  for (const auto& path : o.images)
    if (!fs::is_regular_file(path))
      throw std::invalid_argument("infer: image '" + path + "' not found");
  MultiObjectOptions mo;
  mo.k = o.k;
  mo.use_cullnet = o.use_cullnet;
  mo.min_confidence = o.min_confidence;
  mo.detect_by = o.detect_by;
  mo.zoom = o.zoom;
  MultiObjectEstimator estimator(o.kpn, o.objects, mo);
  const bool several = estimator.size() > 1;
  if (!o.overlay_dir.empty()) fs::create_directories(o.overlay_dir);
  if (!o.out_dir.empty()) fs::create_directories(o.out_dir);
  nlohmann::ordered_json all = nlohmann::ordered_json::array();
  std::vector<BopEstimate> bop;
  int index = 0;  // the image's position on the command line
  std::vector<double> object_ms(estimator.size(), 0.0);
  double kpn_ms = 0;
  size_t bop_found = 0;
  for (const auto& path : o.images) {
    const render::Image image = render::load_image(path);
    const std::vector<ObjectEstimate> found = estimator.estimate(image, K);
    double total_ms = 0;
    for (size_t i = 0; i < found.size(); ++i) {
      total_ms += found[i].estimate.timings.total;
      object_ms[i] += found[i].estimate.timings.total;
      bop_found += found[i].estimate.found() ? 1 : 0;
    }
    kpn_ms += found[0].estimate.timings.resize + found[0].estimate.timings.kpn;
    nlohmann::ordered_json j;
    if (several) {
      j["image"] = path;
      j["objects"] = nlohmann::ordered_json::array();
      for (const auto& oe : found) {
        nlohmann::ordered_json one;
        one["obj_id"] = oe.obj_id;
        const nlohmann::ordered_json est = estimate_to_json(path, oe.estimate, o.use_cullnet);
        for (auto it = est.begin(); it != est.end(); ++it)
          if (it.key() != "image") one[it.key()] = it.value();
        j["objects"].push_back(std::move(one));
      }
      j["total_ms"] = total_ms;
    } else {
      j = estimate_to_json(path, found[0].estimate, o.use_cullnet);
      j["obj_id"] = found[0].obj_id;
    }
    const std::string stem = fs::path(path).stem().string();
    if (!o.out_dir.empty())
      write_text_file((fs::path(o.out_dir) / (stem + ".json")).string(), j.dump(2) + "\n");
    if (!o.overlay_dir.empty())
      render::save_image((fs::path(o.overlay_dir) / (stem + ".png")).string(),
                         several ? draw_objects(image, K, estimator, found, o.use_cullnet)
                                 : draw_estimate(image, K, estimator.object(0).model_keypoints(),
                                                 found[0].estimate, o.use_cullnet));
    all.push_back(std::move(j));
    for (const auto& oe : found) {
      const PoseEstimate& e = oe.estimate;
      if (!e.has_pose()) continue;  // not-found ones too: the BOP toolkit ranks by score
      BopEstimate b;
      std::tie(b.scene_id, b.im_id) = bop_ids_of_path(path, index);
      b.obj_id = oe.obj_id;
      const double c = o.use_cullnet ? e.best().cullnet_confidence : e.best().kpn_confidence;
      b.score = std::isfinite(c) ? c : e.best().kpn_confidence;  // NaN: CullNet did not score it
      b.pose = e.best().pose;
      b.time = total_ms / 1000.0;
      bop.push_back(b);
    }
    ++index;
  }
  if (!o.csv.empty()) write_bop_csv(o.csv, bop);
  // What each object costs (the first one's share holds the KPN forward).
  std::string costs;
  for (size_t i = 0; i < estimator.size(); ++i) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "%sobject %d %.1f ms", i ? ", " : "", estimator.obj_id(i),
                  object_ms[i] / std::max(1, index));
    costs += buf;
  }
  std::fprintf(stderr,
               "infer: %d images, %d poses found; mean per image: %s (the first "
               "object's share includes the KPN's %.1f ms)\n",
               index, static_cast<int>(bop_found), costs.c_str(), kpn_ms / std::max(1, index));
  return all;
}

}  // namespace cullnet::pipeline
