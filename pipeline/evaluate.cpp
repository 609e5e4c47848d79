#include "pipeline/evaluate.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <utility>

#include "data/bop.h"
#include "pipeline/bop_csv.h"
#include "pipeline/correlation.h"
#include "pipeline/detection.h"
#include "pipeline/infer.h"
#include "pipeline/pose_estimator.h"
#include "pipeline/progress.h"
#include "pipeline/svg_plot.h"
#include "pose/bias_correction.h"
#include "pose/confidence.h"
#include "pose/metrics.h"

namespace cullnet::pipeline {
namespace fs = std::filesystem;

namespace {

std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '&')
      out += "&amp;";
    else if (c == '<')
      out += "&lt;";
    else if (c == '>')
      out += "&gt;";
    else if (c == '"')
      out += "&quot;";
    else
      out += c;
  }
  return out;
}

// index.html of a report: metrics.md (its tables as HTML tables, other lines as
// paragraphs), the figures and the overlays, each referenced by its file name in the
// report folder.
std::string report_html(const std::string& md, const std::vector<std::string>& figures,
                        const std::vector<std::string>& overlays) {
  std::string h =
      "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>cullnet evaluation</title>\n"
      "<style>body{font-family:sans-serif;margin:1em 2em}table{border-collapse:collapse}"
      "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}img{margin:4px}</style>"
      "</head><body>\n<h1>cullnet evaluation</h1>\n";
  std::istringstream in(md);
  std::string line;
  bool in_table = false;
  while (std::getline(in, line)) {
    const bool row = !line.empty() && line.front() == '|';
    if (row && line.find("---") != std::string::npos) continue;  // the separator row
    if (row) {
      std::vector<std::string> cells;
      std::stringstream cs(line.substr(1));
      std::string cell;
      while (std::getline(cs, cell, '|')) {
        const size_t a = cell.find_first_not_of(' '), b = cell.find_last_not_of(' ');
        cells.push_back(a == std::string::npos ? "" : cell.substr(a, b - a + 1));
      }
      const char* tag = in_table ? "td" : "th";
      if (!in_table) h += "<table>\n";
      in_table = true;
      h += "<tr>";
      for (const auto& c : cells)
        h += std::string("<") + tag + ">" + html_escape(c) + "</" + tag + ">";
      h += "</tr>\n";
      continue;
    }
    if (in_table) h += "</table>\n";
    in_table = false;
    if (!line.empty()) h += "<p>" + html_escape(line) + "</p>\n";
  }
  if (in_table) h += "</table>\n";
  h += "<h2>Figures</h2>\n";
  for (const auto& f : figures)
    h += "<img src=\"" + html_escape(f) + "\" alt=\"" + html_escape(f) + "\">\n";
  if (!overlays.empty()) {
    h += "<h2>Overlays</h2>\n<p>Projected 3D box of the estimate (green) and of the ground truth "
         "(blue), with the chosen pose's confidence.</p>\n";
    for (const auto& f : overlays)
      h += "<img src=\"" + html_escape(f) + "\" alt=\"" + html_escape(f) + "\">\n";
  }
  return h + "</body></html>\n";
}

constexpr double kInf = std::numeric_limits<double>::infinity();

struct Target {
  const data::Dataset* ds = nullptr;
  int obj = 0;
  const data::ObjectInfo* info = nullptr;
  int class_index = 0;
};

Target find_object(const data::Dataset& ds, int object_id, const std::string& root) {
  if (ds.objects.empty()) throw std::invalid_argument("'" + root + "' has no objects");
  Target t;
  t.ds = &ds;
  t.obj = object_id > 0 ? object_id : ds.objects.begin()->first;
  auto it = ds.objects.find(t.obj);
  if (it == ds.objects.end() || it->second.model_path.empty())
    throw std::invalid_argument("object " + std::to_string(t.obj) + " has no mesh in '" + root +
                                "'");
  t.info = &it->second;
  t.class_index = data::class_index(ds, t.obj);
  return t;
}

const data::Instance* instance_of(const data::Sample& s, int obj) {
  for (const auto& i : s.instances)
    if (i.obj_id == obj) return &i;
  return nullptr;
}

// Errors of one selection method over the split, without and with the bias correction.
struct Errors {
  std::vector<double> e2d, add, cm5deg;  // cm5deg: 1 correct, 0 not
  void add_pose(bool ok, const pose::Pose& est, const pose::Pose& truth, const pose::Intrinsics& K,
                const Eigen::Matrix3Xd& V, bool symmetric, const pose::AdiMetric& adi) {
    if (!ok) {
      e2d.push_back(kInf), add.push_back(kInf), cm5deg.push_back(0);
      return;
    }
    e2d.push_back(pose::reprojection_error_2d(K, V, est, truth));
    add.push_back(symmetric ? adi(est, truth) : pose::add_error(V, est, truth));
    cm5deg.push_back(pose::within_5cm_5deg(est, truth) ? 1 : 0);
  }
};

struct Row {
  std::string method;
  int k = 0;
  bool bias = false;
  Errors errors;
};

double mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0 : s / static_cast<double>(v.size());
}

// Median with failures (+inf) counted as the largest errors; +inf when half or more failed.
double median(std::vector<double> v) {
  if (v.empty()) return kInf;
  const size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(m), v.end());
  return v[m];
}

// "12.3" or "-" for an infinite value.
std::string format_number(double x) {
  if (!std::isfinite(x)) return "-";
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", x);
  return b;
}

// What the reader repaired and skipped, and the images without the evaluated object.
nlohmann::ordered_json data_report(const data::Dataset& ds, size_t without_object) {
  const data::ReadSummary& s = ds.summary;
  nlohmann::ordered_json j;
  j["images_read"] = ds.samples.size();
  j["images_without_object"] = without_object;
  j["rotations_repaired"] = s.rotations_repaired;
  j["max_rotation_error"] = s.max_rotation_error;
  j["instances_skipped"] = s.instances_skipped;
  j["images_skipped"] = s.images_skipped;
  j["scenes_skipped"] = s.scenes_skipped;
  nlohmann::ordered_json msgs = nlohmann::ordered_json::array();
  for (size_t i = 0; i < std::min<size_t>(s.skipped.size(), 20); ++i) msgs.push_back(s.skipped[i]);
  j["skipped_first"] = msgs;
  return j;
}

// Fails on options evaluate() cannot run with, before anything is read.
void check_options(const EvalOptions& o) {
  if (o.dataset.empty() || o.kpn.empty() || o.out_dir.empty())
    throw std::invalid_argument("eval: dataset, KPN weights and output folder are required");
  if (o.ks.empty()) throw std::invalid_argument("eval: empty list of k");
  for (int k : o.ks)
    if (k < 1) throw std::invalid_argument("eval: k must be >= 1, got " + std::to_string(k));
}

// The rows of the table: KPN argmax, then CullNet (with a CullNet), RANSAC and the oracle
// for each k; each without and (with a bias file) with the bias correction.
std::vector<Row> make_rows(const std::vector<int>& ks, bool with_cull, bool with_bias) {
  std::vector<Row> rows;
  auto add_row = [&](const std::string& m, int k) {
    for (bool b : {false, true}) {
      if (b && !with_bias) continue;
      rows.push_back({m, k, b, {}});
    }
  };
  add_row("kpn-argmax", 1);
  for (int k : ks) {
    if (with_cull) add_row("cullnet", k);
    add_row("ransac", k);
    add_row("oracle", k);
  }
  return rows;
}

Errors& row_errors(std::vector<Row>& rows, const std::string& m, int k, bool b) {
  for (auto& r : rows)
    if (r.method == m && r.k == k && r.bias == b) return r.errors;
  throw std::logic_error("eval: no row " + m);
}

// The images of the split that show the object, at most max_images of them. Multi-object
// splits (Occlusion LINEMOD) have images without it: not errors, only counted
// (`without_object`) in the report.
std::vector<int> images_of_object(const data::Dataset& ds, int obj, const EvalOptions& o,
                                  size_t& without_object, std::vector<int>& absent) {
  std::vector<int> samples;
  absent.clear();
  for (size_t s = 0; s < ds.samples.size(); ++s)
    (instance_of(ds.samples[s], obj) ? samples : absent).push_back(static_cast<int>(s));
  without_object = absent.size();
  if (o.max_images >= 0 && static_cast<int>(samples.size()) > o.max_images)
    samples.resize(static_cast<size_t>(o.max_images));
  if (o.max_images >= 0 && static_cast<int>(absent.size()) > o.max_images)
    absent.resize(static_cast<size_t>(o.max_images));
  if (samples.empty())
    throw std::invalid_argument("eval: no image of object " + std::to_string(obj) + " in '" +
                                o.dataset + "/" + o.split + "'");
  return samples;
}

// What an evaluation works with, fixed for the whole split.
struct EvalSetup {
  const EvalOptions& o;
  const data::Dataset& ds;
  const Target& tg;
  PoseEstimator& est;
  const Eigen::Matrix3Xd& V;  // the mesh's vertices (model frame, metres)
  const pose::AdiMetric& adi;
  bool with_cull = false;
  bool with_bias = false;
  double bias = 0;  // the z offset of the bias correction (0: none)
  int kmax = 0;     // the largest k: the proposals made per image
};

// What the images give, accumulated over the split.
struct Tally {
  std::vector<Row> rows;
  // Per valid top-kmax proposal: its true calibrated confidence (eq. 2-3), the KPN's and
  // CullNet's (NaN without one); the paper's Figure 1.
  std::vector<double> true_conf, kpn_conf, cull_conf;
  // proposals.csv: one line per proposal of every image with the object (the image's BOP
  // ids, -1 without them; the proposal's rank in the KPN's order, validity, confidences, the
  // true one and the 2D error), so that a selection rule can be studied without running the
  // networks again.
  std::string proposals_csv =
      "scene_id,im_id,rank,valid,kpn_confidence,cullnet_confidence,true_confidence,"
      "error_2d_px\n";
  std::vector<double> latency_ms;  // per image
  EstimateTimings stage_ms;        // summed over the images, per stage of the estimate
  // Per image: how many cells the KPN argmax's cell is from the responsible one (the cell
  // of its scale holding the projected centre; Chebyshev distance), and its 2D error.
  std::vector<int> argmax_cell_distance;
  std::vector<double> argmax_error_2d;
  // results.csv: per image the pose a user of PoseEstimator gets (CullNet's pick over the
  // largest k, or the KPN's argmax without CullNet; bias applied when given).
  std::vector<BopEstimate> bop;
  // Detection (pipeline/detection.h): per image with / without the object, the score of
  // that same pose (NaN: none).
  std::vector<double> present_score, absent_score;
};

// The pose each method picks on one image, recorded in its rows (with the bias
// correction applied to the same pose in the +bias rows).
class ImageRecorder {
 public:
  ImageRecorder(const EvalSetup& e, const data::Sample& sample, const pose::Pose& truth,
                Tally& tally)
      : e_(e), sample_(sample), truth_(truth), tally_(tally) {}

  void record(const std::string& m, int k, bool ok, const pose::Pose& p) const {
    const bool symmetric = e_.tg.info->symmetric;
    row_errors(tally_.rows, m, k, false)
        .add_pose(ok, p, truth_, sample_.K, e_.V, symmetric, e_.adi);
    if (e_.with_bias) {
      pose::Pose q = p;
      q.t.z() += e_.bias;
      row_errors(tally_.rows, m, k, true)
          .add_pose(ok, q, truth_, sample_.K, e_.V, symmetric, e_.adi);
    }
  }

 private:
  const EvalSetup& e_;
  const data::Sample& sample_;
  const pose::Pose& truth_;
  Tally& tally_;
};

// The valid one of the first n proposals with the highest CullNet score; -1: none.
int cullnet_pick(const std::vector<PoseHypothesis>& hyps, size_t n) {
  int best = -1;
  for (size_t i = 0; i < n; ++i)
    if (hyps[i].valid && (best < 0 || hyps[i].cullnet_confidence >
                                          hyps[static_cast<size_t>(best)].cullnet_confidence))
      best = static_cast<int>(i);
  return best;
}

// The detection score of PoseEstimator::estimate (pose_estimator.h, step 6) over the
// largest k: the KPN's most confident valid proposal, or the confidence of the pose a user
// gets (CullNet's pick, the KPN's argmax without CullNet); NaN when no pose is valid.
double user_score(const EvalSetup& e, const std::vector<PoseHypothesis>& hyps) {
  const int best =
      e.with_cull ? cullnet_pick(hyps, hyps.size()) : (!hyps.empty() && hyps[0].valid ? 0 : -1);
  if (best < 0) return std::nan("");
  if (e.o.detect_by == DetectionScore::kKpn) {
    double top = -1;
    for (const auto& h : hyps)
      if (h.valid) top = std::max(top, h.kpn_confidence);
    return top;
  }
  const PoseHypothesis& h = hyps[static_cast<size_t>(best)];
  return e.with_cull ? h.cullnet_confidence : h.kpn_confidence;
}

// An image without the object: only the score that decides "not found".
void evaluate_absent_image(const EvalSetup& e, const data::Sample& sample, Tally& tally) {
  const render::Image img = render::load_image(sample.image_path);
  std::vector<PoseHypothesis> hyps = e.est.propose(img, sample.K, e.kmax);
  if (e.with_cull) e.est.score(img, sample.K, hyps);
  tally.absent_score.push_back(user_score(e, hyps));
}

// The oracle: the valid one of the first n proposals nearest the truth in 2D error, which
// no selection among them can beat (CullNet's headroom); -1: none.
int oracle_pick(const EvalSetup& e, const data::Sample& sample,
                const std::vector<PoseHypothesis>& hyps, size_t n, const pose::Pose& truth) {
  int best = -1;
  double best_error = kInf;
  for (size_t i = 0; i < n; ++i) {
    if (!hyps[i].valid) continue;
    const double err = pose::reprojection_error_2d(sample.K, e.V, hyps[i].pose, truth);
    if (err < best_error) best_error = err, best = static_cast<int>(i);
  }
  return best;
}

// RANSAC PnP over the keypoints of the first n proposals, pooled.
RansacResult ransac_pick(const EvalSetup& e, const data::Sample& sample,
                         const std::vector<PoseHypothesis>& hyps, size_t n) {
  std::vector<Eigen::Matrix2Xd> kps;
  for (size_t i = 0; i < n; ++i) kps.push_back(hyps[i].keypoints);
  Eigen::Matrix3Xd Xw;
  Eigen::Matrix2Xd u;
  pool_correspondences(e.est.model_keypoints(), kps, Xw, u);
  return ransac_pnp(sample.K, Xw, u, e.o.ransac);
}

// overlays/<image>.png: the proposals (ranked by CullNet when there is one, bias applied)
// and the ground truth drawn over the image.
void save_overlay(const EvalSetup& e, const data::Sample& sample, const render::Image& img,
                  const std::vector<PoseHypothesis>& hyps, const pose::Pose& truth) {
  PoseEstimate est;
  est.hypotheses = hyps;
  if (e.with_cull)
    std::stable_sort(est.hypotheses.begin(), est.hypotheses.end(),
                     [](const PoseHypothesis& a, const PoseHypothesis& b) {
                       if (a.valid != b.valid) return a.valid;
                       return a.cullnet_confidence > b.cullnet_confidence;
                     });
  for (auto& h : est.hypotheses) h.pose.t.z() += e.bias;
  render::save_image(
      (fs::path(e.o.out_dir) / "overlays" / (fs::path(sample.image_path).stem().string() + ".png"))
          .string(),
      draw_estimate(img, sample.K, e.est.model_keypoints(), est, e.with_cull, &truth));
}

// The image's line of results.csv (BOP's format, pipeline/bop_csv.h): the pick of the
// largest k (CullNet's, else the KPN's argmax), nothing when no proposal gave a pose or
// the dataset has no BOP ids (LINEMOD's layout).
void add_bop_estimate(const EvalSetup& e, const data::Sample& sample,
                      const std::vector<PoseHypothesis>& hyps, double latency_ms, Tally& tally) {
  if (sample.scene_id < 0 || sample.image_id < 0) return;
  const int best =
      e.with_cull ? cullnet_pick(hyps, hyps.size()) : (!hyps.empty() && hyps[0].valid ? 0 : -1);
  if (best < 0) return;
  const PoseHypothesis& h = hyps[static_cast<size_t>(best)];
  BopEstimate b;
  b.scene_id = sample.scene_id, b.im_id = sample.image_id, b.obj_id = e.tg.obj;
  const double c = e.with_cull ? h.cullnet_confidence : h.kpn_confidence;
  b.score = std::isfinite(c) ? c : h.kpn_confidence;  // NaN: CullNet did not score it
  b.pose = h.pose;
  b.pose.t.z() += e.bias;
  b.time = latency_ms / 1000.0;
  tally.bop.push_back(b);
}

// Chebyshev distance from the proposing cell of h to the responsible cell of its scale
// (pose/proposals.h: the grid maps [0, W) onto the image's width); -1 when the centre
// projects outside the image.
int cell_distance(const EvalSetup& e, const data::Sample& sample, const PoseHypothesis& h,
                  const pose::Pose& truth) {
  const int64_t G = e.est.kpn_input_size() >> (5 - h.scale);  // S/32, S/16, S/8
  const Eigen::Vector3d centre = e.est.model_keypoints().col(0);
  const Eigen::Vector2d c = pose::project(sample.K, truth, centre);
  const double x = c.x() / sample.width * static_cast<double>(G);
  const double y = c.y() / sample.height * static_cast<double>(G);
  if (!(x >= 0 && y >= 0 && x < static_cast<double>(G) && y < static_cast<double>(G))) return -1;
  return std::max(std::abs(h.col - static_cast<int>(x)), std::abs(h.row - static_cast<int>(y)));
}

// One test image: its proposals (scored by CullNet when there is one), their confidences
// for Figure 1, every method's pick for every k, the overlay when asked, and the latency.
void evaluate_image(const EvalSetup& e, const data::Sample& sample, bool overlay, Tally& tally) {
  const pose::Pose& truth = instance_of(sample, e.tg.obj)->pose;
  const render::Image img = render::load_image(sample.image_path);
  EstimateTimings tm;
  std::vector<PoseHypothesis> hyps = e.est.propose(img, sample.K, e.kmax, &tm);
  if (e.with_cull) e.est.score(img, sample.K, hyps, &tm);
  for (size_t i = 0; i < hyps.size(); ++i) {
    const PoseHypothesis& h = hyps[i];
    double true_c = std::nan(""), err = std::nan("");
    if (h.valid) {
      true_c = pose::calibrated_confidence(sample.K, e.V, h.pose, truth);
      err = pose::reprojection_error_2d(sample.K, e.V, h.pose, truth);
      tally.true_conf.push_back(true_c);
      tally.kpn_conf.push_back(h.kpn_confidence);
      tally.cull_conf.push_back(e.with_cull ? h.cullnet_confidence : std::nan(""));
    }
    char line[256];
    std::snprintf(line, sizeof line, "%d,%d,%zu,%d,%.6g,%.6g,%.6g,%.6g\n", sample.scene_id,
                  sample.image_id, i, h.valid ? 1 : 0, h.kpn_confidence,
                  e.with_cull ? h.cullnet_confidence : std::nan(""), true_c, err);
    tally.proposals_csv += line;
  }
  const ImageRecorder rec(e, sample, truth, tally);
  const bool any = !hyps.empty() && hyps[0].valid;
  rec.record("kpn-argmax", 1, any, any ? hyps[0].pose : pose::Pose{});
  if (any && !hyps[0].zoomed) {  // a zoomed cell is one of the window's grid
    tally.argmax_cell_distance.push_back(cell_distance(e, sample, hyps[0], truth));
    tally.argmax_error_2d.push_back(
        pose::reprojection_error_2d(sample.K, e.V, hyps[0].pose, truth));
  }
  for (int k : e.o.ks) {
    const size_t n = std::min(hyps.size(), static_cast<size_t>(k));
    if (e.with_cull) {
      const int best = cullnet_pick(hyps, n);
      rec.record("cullnet", k, best >= 0,
                 best >= 0 ? hyps[static_cast<size_t>(best)].pose : pose::Pose{});
    }
    const RansacResult rr = ransac_pick(e, sample, hyps, n);
    rec.record("ransac", k, rr.pnp.ok, rr.pnp.pose);
    const int nearest = oracle_pick(e, sample, hyps, n, truth);
    rec.record("oracle", k, nearest >= 0,
               nearest >= 0 ? hyps[static_cast<size_t>(nearest)].pose : pose::Pose{});
  }
  if (overlay) save_overlay(e, sample, img, hyps, truth);
  EstimateTimings& sum = tally.stage_ms;
  sum.resize += tm.resize, sum.kpn += tm.kpn, sum.decode += tm.decode, sum.epnp += tm.epnp;
  sum.masks += tm.masks, sum.patches += tm.patches, sum.cullnet += tm.cullnet;
  tally.latency_ms.push_back(tm.resize + tm.kpn + tm.decode + tm.epnp + tm.masks + tm.patches +
                             tm.cullnet);
  add_bop_estimate(e, sample, hyps, tally.latency_ms.back(), tally);
  tally.present_score.push_back(user_score(e, hyps));
}

// The KPN argmax's cell against the responsible one, grouped by distance (0, 1, more),
// with the median 2D error of each group: how much of the argmax's error is a cell that
// the keypoint loss trains less or not at all (pipeline/kpn_loss.h, cell_radius).
struct CellGroup {
  const char* name;
  int count = 0;
  std::vector<double> errors;
};

std::array<CellGroup, 3> argmax_cell_groups(const Tally& t) {
  std::array<CellGroup, 3> g = {CellGroup{"the responsible cell", 0, {}},
                                CellGroup{"one cell off", 0, {}},
                                CellGroup{"farther (or the centre off the image)", 0, {}}};
  for (size_t i = 0; i < t.argmax_cell_distance.size(); ++i) {
    const int d = t.argmax_cell_distance[i];
    CellGroup& c = g[d == 0 ? 0 : d == 1 ? 1 : 2];
    ++c.count;
    c.errors.push_back(t.argmax_error_2d[i]);
  }
  return g;
}

// metrics.json's description of the run, ahead of its results.
nlohmann::ordered_json run_json(const EvalSetup& e, size_t images, size_t without_object,
                                double diameter, const pose::BiasCorrection& bias_file,
                                const Tally& tally) {
  nlohmann::ordered_json out;
  out["dataset"] = e.o.dataset;
  out["split"] = e.o.split;
  out["object"] = e.tg.obj;
  out["images"] = images;
  out["data"] = data_report(e.ds, without_object);
  out["diameter_m"] = diameter;
  out["symmetric"] = e.tg.info->symmetric;
  out["bias_z_offset_m"] = e.bias;
  // The zoom pass's share in force (0: off; pipeline/zoom_window.h) and its largest zoom.
  out["zoom_fill"] = e.est.options().zoom.fill;
  out["max_zoom"] = e.est.options().zoom.max_zoom;
  out["zoom_passes"] = e.est.options().zoom.passes;
  out["shift_views"] = e.est.options().zoom.shift_views;  // pipeline/shift_views.h; 1: off
  out["mean_latency_ms"] = mean(tally.latency_ms);
  const double n = std::max<double>(1, static_cast<double>(tally.latency_ms.size()));
  const EstimateTimings& st = tally.stage_ms;
  out["mean_stage_ms"] = {{"resize", st.resize / n},  {"kpn", st.kpn / n},
                          {"decode", st.decode / n},  {"epnp", st.epnp / n},
                          {"masks", st.masks / n},    {"patches", st.patches / n},
                          {"cullnet", st.cullnet / n}};
  nlohmann::ordered_json cells = nlohmann::ordered_json::array();
  for (const CellGroup& c : argmax_cell_groups(tally))
    cells.push_back(
        {{"cell", c.name},
         {"images", c.count},
         {"median_2d_px",
          c.errors.empty() ? nlohmann::ordered_json() : nlohmann::ordered_json(median(c.errors))}});
  out["argmax_cell"] = cells;
  if (e.with_bias)
    out["bias_correction"] = {{"z_offset_m", bias_file.z_offset},
                              {"fitted_offset_m", bias_file.fitted_offset},
                              {"accepted", bias_file.accepted},
                              {"reason", bias_file.reason}};
  return out;
}

// The metrics of one row. The paper's thresholds (2D 5 px, ADD(-S) 10 % of the diameter)
// first; looser ones and the medians show how far off the poses are when few pass them
// (small, briefly trained networks).
struct RowMetrics {
  double a2d = 0, a2d10 = 0, a2d20 = 0;  // 2D < 5, 10, 20 px
  double aadd = 0, aadd30 = 0;           // ADD(-S) < 10 %, 30 % of the diameter
  double med2d = 0, medadd = 0;          // median 2D (px), median ADD(-S) (% of d)
  double a5 = 0;                         // 5 cm 5 deg
};

RowMetrics metrics_of(const Row& r, double diameter) {
  RowMetrics m;
  m.a2d = pose::accuracy_at(r.errors.e2d, 5.0);
  m.a2d10 = pose::accuracy_at(r.errors.e2d, 10.0);
  m.a2d20 = pose::accuracy_at(r.errors.e2d, 20.0);
  m.aadd = pose::accuracy_at(r.errors.add, 0.1 * diameter);
  m.aadd30 = pose::accuracy_at(r.errors.add, 0.3 * diameter);
  m.med2d = median(r.errors.e2d);
  m.medadd = 100 * median(r.errors.add) / diameter;
  m.a5 = mean(r.errors.cm5deg);
  return m;
}

// One entry of metrics.json's "results": the metrics and both accuracy curves.
nlohmann::ordered_json row_json(const Row& r, const RowMetrics& m, double diameter) {
  nlohmann::ordered_json j;
  j["method"] = r.method;
  j["k"] = r.k;
  j["bias_correction"] = r.bias;
  j["acc_2d_5px"] = m.a2d;
  j["acc_2d_10px"] = m.a2d10;
  j["acc_2d_20px"] = m.a2d20;
  j["median_2d_px"] = std::isfinite(m.med2d) ? nlohmann::ordered_json(m.med2d) : nullptr;
  j["acc_add_10"] = m.aadd;
  j["acc_add_30"] = m.aadd30;
  j["median_add_pct"] = std::isfinite(m.medadd) ? nlohmann::ordered_json(m.medadd) : nullptr;
  j["acc_5cm5deg"] = m.a5;
  const auto c2 = pose::accuracy_curve_2d(r.errors.e2d);
  const auto ca = pose::accuracy_curve_add(r.errors.add, diameter);
  j["curve_2d"] = {{"thresholds_px", c2.thresholds}, {"accuracy", c2.accuracy}};
  j["curve_add"] = {{"thresholds_m", ca.thresholds}, {"accuracy", ca.accuracy}};
  return j;
}

// One line of metrics.md's table.
std::string row_markdown(const Row& r, const RowMetrics& m) {
  char line[512];
  std::snprintf(line, sizeof line,
                "| %s | %d | %s | %.1f %% | %.1f %% | %.1f %% | %s | %.1f %% | %.1f %% | %s | "
                "%.1f %% |\n",
                r.method.c_str(), r.k, r.bias ? "yes" : "no", 100 * m.a2d, 100 * m.a2d10,
                100 * m.a2d20, format_number(m.med2d).c_str(), 100 * m.aadd, 100 * m.aadd30,
                format_number(m.medadd).c_str(), 100 * m.a5);
  return line;
}

// The results: metrics.json's "results" into `out`, and metrics.md's table.
std::string results(const std::vector<Row>& rows, double diameter, nlohmann::ordered_json& out) {
  nlohmann::ordered_json jr = nlohmann::ordered_json::array();
  std::string md =
      "| method | k | bias corr. | 2D < 5 px | 2D < 10 px | 2D < 20 px | median 2D (px) | "
      "ADD(-S) < 10% d | ADD(-S) < 30% d | median ADD(-S) (% d) | 5 cm 5 deg |\n"
      "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
  for (const Row& r : rows) {
    const RowMetrics m = metrics_of(r, diameter);
    jr.push_back(row_json(r, m, diameter));
    md += row_markdown(r, m);
  }
  out["results"] = jr;
  return md;
}

// Figure 1: the correlation of KPN (and CullNet) confidences with the true calibrated
// confidence, as metrics.json's "confidence_correlation" into `out` and a metrics.md line.
std::string confidence_correlation(const Tally& t, bool with_cull, int kmax,
                                   nlohmann::ordered_json& out) {
  nlohmann::ordered_json fig;
  fig["proposals"] = t.true_conf.size();
  fig["kpn"] = {{"pearson", pearson(t.true_conf, t.kpn_conf)},
                {"spearman", spearman(t.true_conf, t.kpn_conf)}};
  if (with_cull)
    fig["cullnet"] = {{"pearson", pearson(t.true_conf, t.cull_conf)},
                      {"spearman", spearman(t.true_conf, t.cull_conf)}};
  auto finite_or_null = [](nlohmann::ordered_json& j) {
    for (auto& [key, v] : j.items())
      if (v.is_number_float() && !std::isfinite(v.get<double>())) v = nullptr;
  };
  finite_or_null(fig["kpn"]);
  if (with_cull) finite_or_null(fig["cullnet"]);
  out["confidence_correlation"] = fig;
  char corr[256];
  std::snprintf(corr, sizeof corr,
                "\nConfidence vs true calibrated confidence over %zu top-%d proposals: KPN "
                "Pearson %.3f, Spearman %.3f",
                t.true_conf.size(), kmax, pearson(t.true_conf, t.kpn_conf),
                spearman(t.true_conf, t.kpn_conf));
  std::string md = corr;
  if (with_cull) {
    std::snprintf(corr, sizeof corr, "; CullNet Pearson %.3f, Spearman %.3f",
                  pearson(t.true_conf, t.cull_conf), spearman(t.true_conf, t.cull_conf));
    md += corr;
  }
  return md + ".\n";
}

std::string argmax_cell_markdown(const Tally& t) {
  if (t.argmax_cell_distance.empty()) return "";
  std::string md = "\nKPN argmax's cell:";
  const char* sep = " ";
  for (const CellGroup& c : argmax_cell_groups(t)) {
    char part[160];
    std::snprintf(part, sizeof part, "%s%s in %d images (median 2D %s px)", sep, c.name, c.count,
                  c.errors.empty() ? "-" : format_number(median(c.errors)).c_str());
    md += part;
    sep = "; ";
  }
  return md + ".\n";
}

// metrics.md's closing notes: images and latency, the bias correction, the data.
std::string notes_markdown(const EvalSetup& e, size_t images, size_t without_object,
                           const pose::BiasCorrection& b, const Tally& t) {
  char corr[512];
  const double n = std::max<double>(1, static_cast<double>(t.latency_ms.size()));
  const EstimateTimings& st = t.stage_ms;
  std::snprintf(corr, sizeof corr,
                "\n%zu test images; mean latency %.1f ms per image (resize %.1f, KPN %.1f, "
                "decode %.2f, EPnP %.2f, masks %.1f, patches %.1f, CullNet %.1f; reading the "
                "image file and the metrics not included).\n",
                images, mean(t.latency_ms), st.resize / n, st.kpn / n, st.decode / n, st.epnp / n,
                st.masks / n, st.patches / n, st.cullnet / n);
  std::string md = corr;
  const ZoomOptions& z = e.est.options().zoom;
  if (z.fill > 0) {
    char line[200];
    std::snprintf(line, sizeof line,
                  "\nZoom pass: on, %d pass%s, the best proposal's keypoint box at %.3g of the "
                  "window (at most %.3gx); the KPN time includes the zoom passes' forwards.\n",
                  z.passes, z.passes == 1 ? "" : "es", z.fill, z.max_zoom);
    md += line;
  } else {
    md += "\nZoom pass: off.\n";
  }
  if (z.shift_views > 1)
    md += "Shift views: " + std::to_string(z.shift_views) +
          " (the last pass's keypoints averaged over its window shifted by half a cell; the "
          "KPN time includes their forwards).\n";
  else
    md += "Shift views: off.\n";
  if (e.with_bias) {
    char line[400];
    std::snprintf(line, sizeof line,
                  "\nBias correction: %s, z offset %.4f m (fitted %.4f m on %ld poses; median "
                  "|e_z| %.4f -> %.4f m)%s%s.\n",
                  b.accepted ? "accepted" : "refused", b.z_offset, b.fitted_offset, b.samples,
                  b.median_abs_before, b.median_abs_after, b.reason.empty() ? "" : ": ",
                  b.reason.c_str());
    md += line;
  }
  md += argmax_cell_markdown(t);
  return md + "\nData: " + std::to_string(without_object) + " images of the split without object " +
         std::to_string(e.tg.obj) + " (used for detection only). " + data::summary_line(e.ds) +
         "\n";
}

// curve_2d.svg, curve_add.svg (one series per row) and confidence_scatter.svg (Figure
// 1); returns their file names.
std::vector<std::string> write_plots(const std::string& out_dir, const std::vector<Row>& rows,
                                     const Tally& t, bool with_cull, double diameter) {
  std::vector<PlotSeries> s2d, sadd;
  for (size_t i = 0; i < rows.size(); ++i) {
    const Row& r = rows[i];
    const std::string name = r.method +
                             (r.method == "kpn-argmax" ? "" : " k=" + std::to_string(r.k)) +
                             (r.bias ? " +bias" : "");
    const auto c2 = pose::accuracy_curve_2d(r.errors.e2d);
    const auto ca = pose::accuracy_curve_add(r.errors.add, diameter);
    std::vector<double> xa;
    for (double x : ca.thresholds) xa.push_back(100 * x / diameter);
    s2d.push_back({name, c2.thresholds, c2.accuracy, ""});
    sadd.push_back({name, xa, ca.accuracy, ""});
  }
  write_text_file(
      (fs::path(out_dir) / "curve_2d.svg").string(),
      svg_line_plot(s2d, {"2D reprojection", "threshold (px)", "accuracy", 640, 420, 0, 40, 0, 1}));
  write_text_file((fs::path(out_dir) / "curve_add.svg").string(),
                  svg_line_plot(sadd, {"ADD(-S)", "threshold (% of diameter)", "accuracy", 640, 420,
                                       0, 50, 0, 1}));
  std::vector<PlotSeries> sc = {{"KPN confidence", t.true_conf, t.kpn_conf, ""}};
  if (with_cull) sc.push_back({"CullNet confidence", t.true_conf, t.cull_conf, ""});
  write_text_file(
      (fs::path(out_dir) / "confidence_scatter.svg").string(),
      svg_scatter_plot(sc, {"Predicted vs true calibrated confidence (Fig. 1)",
                            "true calibrated confidence", "predicted", 640, 420, 0, 1, 0, 1}));
  return {"curve_2d.svg", "curve_add.svg", "confidence_scatter.svg"};
}

// The learning curve of one training log: the raw per-step loss in light grey and its
// exponential moving average (span: 2 % of the steps) over it, on a log scale, as
// learning_<log>.svg; returns the file name.
std::string write_learning_curve(const std::string& out_dir, const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::invalid_argument("eval: learning-curve log '" + path + "' not found");
  std::string name = fs::path(path).stem().string();
  if (name.size() > 4 && name.compare(name.size() - 4, 4, "_log") == 0)
    name.resize(name.size() - 4);
  PlotSeries raw{"loss per step", {}, {}, "#cccccc"};
  std::string line;
  while (std::getline(in, line)) {
    const auto j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_discarded() || !j.contains("loss") || !j["loss"].is_number()) continue;
    raw.x.push_back(j["iteration"].get<double>());
    raw.y.push_back(std::log10(std::max(1e-12, j["loss"].get<double>())));
  }
  PlotSeries smooth{"moving average", raw.x, {}, "#1f77b4"};
  const double span = std::clamp(0.02 * static_cast<double>(raw.y.size()), 1.0, 1000.0);
  const double alpha = 2.0 / (span + 1.0);
  double ema = raw.y.empty() ? 0.0 : raw.y.front();
  for (double y : raw.y) smooth.y.push_back(ema = alpha * y + (1 - alpha) * ema);
  const std::string file = "learning_" + name + ".svg";
  write_text_file(
      (fs::path(out_dir) / file).string(),
      svg_line_plot({raw, smooth}, {"Training loss: " + name, "iteration", "log10 loss"}));
  return file;
}

// The overlay images written, as paths relative to the report folder, sorted.
std::vector<std::string> overlay_files(const std::string& out_dir, int overlays) {
  std::vector<std::string> files;
  if (overlays > 0)
    for (const auto& entry : fs::directory_iterator(fs::path(out_dir) / "overlays"))
      if (entry.path().extension() == ".png")
        files.push_back("overlays/" + entry.path().filename().string());
  std::sort(files.begin(), files.end());
  return files;
}

}  // namespace

nlohmann::ordered_json evaluate(const EvalOptions& o) {
  check_options(o);
  const data::Dataset ds = data::read_bop(o.dataset, o.split);
  std::fprintf(stderr, "%s\n", data::summary_line(ds).c_str());
  const Target tg = find_object(ds, o.object_id, o.dataset);
  const bool with_cull = !o.cullnet.empty();
  PoseEstimatorOptions eo;
  eo.use_cullnet = with_cull;
  eo.mesh_scale = tg.info->model_scale;
  eo.class_id = tg.class_index;
  eo.obj_id = tg.obj;
  eo.zoom = o.zoom;
  PoseEstimator est(o.kpn, o.cullnet, tg.info->model_path, eo);
  const pose::AdiMetric adi(est.mesh().vertices);
  const double diameter = tg.info->diameter > 0 ? tg.info->diameter : est.object_diameter();
  EvalSetup e{o, ds, tg, est, est.mesh().vertices, adi};
  e.with_cull = with_cull;
  e.with_bias = !o.bias_file.empty();
  pose::BiasCorrection bias_file;
  if (e.with_bias) e.bias = (bias_file = pose::load_bias(o.bias_file)).z_offset;
  e.kmax = *std::max_element(o.ks.begin(), o.ks.end());

  Tally tally;
  tally.rows = make_rows(o.ks, e.with_cull, e.with_bias);
  if (o.overlays > 0) fs::create_directories(fs::path(o.out_dir) / "overlays");
  fs::create_directories(o.out_dir);
  size_t without_object = 0;
  std::vector<int> absent;
  const std::vector<int> samples = images_of_object(ds, tg.obj, o, without_object, absent);
  ProgressBar bar("eval", static_cast<int64_t>(samples.size() + absent.size()), 0,
                  o.progress ? stderr : nullptr);
  int done = 0;
  for (int s : samples) {
    evaluate_image(e, ds.samples[static_cast<size_t>(s)], done < o.overlays, tally);
    bar.update(++done, 1, {});
  }
  for (int s : absent) {
    evaluate_absent_image(e, ds.samples[static_cast<size_t>(s)], tally);
    bar.update(++done, 1, {});
  }
  bar.finish();
  const DetectionSummary detection =
      summarize_detection(tally.present_score, tally.absent_score, o.min_confidence);

  nlohmann::ordered_json out =
      run_json(e, samples.size(), without_object, diameter, bias_file, tally);
  std::string md = results(tally.rows, diameter, out);
  md += confidence_correlation(tally, e.with_cull, e.kmax, out);
  out["detection"] = detection_json(detection);
  md += detection_markdown(detection, o.detect_by == DetectionScore::kCullNet && with_cull
                                          ? "CullNet's confidence"
                                          : "the KPN's confidence");
  out["detection"]["score"] =
      o.detect_by == DetectionScore::kCullNet && with_cull ? "cullnet" : "kpn";
  md += notes_markdown(e, samples.size(), without_object, bias_file, tally);
  std::vector<std::string> figures =
      write_plots(o.out_dir, tally.rows, tally, e.with_cull, diameter);
  for (const auto& path : o.learning_curves)
    figures.push_back(write_learning_curve(o.out_dir, path));
  write_text_file((fs::path(o.out_dir) / "index.html").string(),
                  report_html(md, figures, overlay_files(o.out_dir, o.overlays)));
  write_text_file((fs::path(o.out_dir) / "metrics.md").string(), md);
  write_text_file((fs::path(o.out_dir) / "metrics.json").string(), out.dump(2) + "\n");
  write_bop_csv((fs::path(o.out_dir) / "results.csv").string(), tally.bop);
  write_text_file((fs::path(o.out_dir) / "proposals.csv").string(), tally.proposals_csv);
  return out;
}

pose::BiasCorrection compute_bias(const BiasOptions& o) {
  if (o.dataset.empty() || o.kpn.empty() || o.out.empty())
    throw std::invalid_argument("bias: dataset, KPN weights and output file are required");
  const data::Dataset ds = data::read_bop(o.dataset, o.split);
  std::fprintf(stderr, "%s\n", data::summary_line(ds).c_str());
  const Target tg = find_object(ds, o.object_id, o.dataset);
  PoseEstimatorOptions eo;
  eo.k = o.k;
  eo.use_cullnet = !o.cullnet.empty();
  eo.mesh_scale = tg.info->model_scale;
  eo.class_id = tg.class_index;
  eo.obj_id = tg.obj;
  eo.zoom = o.zoom;
  PoseEstimator est(o.kpn, o.cullnet, tg.info->model_path, eo);
  std::vector<double> ez;
  std::vector<std::pair<pose::Pose, pose::Pose>> fitted;  // (estimate, truth) per e_z
  std::vector<pose::Intrinsics> fitted_K;
  std::vector<const data::Sample*> samples;
  for (const auto& sample : ds.samples)
    if (instance_of(sample, tg.obj) != nullptr &&
        (o.max_images < 0 || static_cast<int>(samples.size()) < o.max_images))
      samples.push_back(&sample);
  if (samples.empty())
    throw std::invalid_argument("bias: no image of object " + std::to_string(tg.obj) + " in '" +
                                o.dataset + "/" + o.split + "'");
  ProgressBar bar("bias", static_cast<int64_t>(samples.size()), 0, o.progress ? stderr : nullptr);
  int n = 0;
  for (const data::Sample* sample : samples) {
    const data::Instance* inst = instance_of(*sample, tg.obj);
    const PoseEstimate e = est.estimate(render::load_image(sample->image_path), sample->K);
    if (e.has_pose()) {  // every pose, whatever its score: the fit needs them all
      ez.push_back(inst->pose.t.z() - e.best().pose.t.z());  // e_z = t_z gt - t_z est
      fitted.emplace_back(e.best().pose, inst->pose);
      fitted_K.push_back(sample->K);
    }
    bar.update(++n, 1, {});
  }
  bar.finish();
  if (ez.empty())
    throw std::runtime_error("bias: no pose estimated on any image of '" + o.dataset + "/" +
                             o.split + "'");
  pose::BiasCorrection b =
      pose::fit_z_bias(fs::path(tg.info->model_path).stem().string(), ez, o.bins);
  // The poses' 2D and ADD errors without and with the fitted offset: it must not make them
  // worse (pose/bias_correction.h).
  pose::BiasEvidence evidence;
  const Eigen::Matrix3Xd& V = est.mesh().vertices;
  for (size_t i = 0; i < fitted.size(); ++i) {
    const pose::Pose& truth = fitted[i].second;
    const pose::Pose corrected = pose::apply_bias(b, fitted[i].first);
    evidence.proj_before.push_back(
        pose::reprojection_error_2d(fitted_K[i], V, fitted[i].first, truth));
    evidence.proj_after.push_back(pose::reprojection_error_2d(fitted_K[i], V, corrected, truth));
    evidence.add_before.push_back(pose::add_error(V, fitted[i].first, truth));
    evidence.add_after.push_back(pose::add_error(V, corrected, truth));
  }
  pose::check_z_bias(b, ez, o.force, &evidence);
  if (!b.accepted)
    std::fprintf(stderr, "bias: warning: %s the fitted offset %.4f m: %s%s\n",
                 o.force ? "--force applies" : "refused", b.fitted_offset, b.reason.c_str(),
                 o.force ? "" : " (written as 0; --force applies it anyway)");
  pose::save_bias(o.out, b);
  return b;
}

}  // namespace cullnet::pipeline
