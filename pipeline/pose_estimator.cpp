#include "pipeline/pose_estimator.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <sstream>
#include <stdexcept>

#include "nn/models/network_file.h"
#include "pipeline/shift_views.h"
#include "pose/bias_correction.h"
#include "pose/mesh.h"
#include "pose/model_info.h"
#include "render/patch.h"

namespace cullnet::pipeline {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

}  // namespace

pose::Intrinsics parse_intrinsics(const std::string& text) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    size_t used = 0;
    double x = 0;
    try {
      x = std::stod(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used == 0 || used != item.size() || !std::isfinite(x))
      throw std::invalid_argument("camera '" + text + "': '" + item + "' is not a number");
    v.push_back(x);
  }
  if (v.size() != 4)
    throw std::invalid_argument("camera '" + text + "': expected fx,fy,cx,cy (4 numbers), got " +
                                std::to_string(v.size()));
  if (!(v[0] > 0) || !(v[1] > 0))
    throw std::invalid_argument("camera '" + text + "': fx and fy must be positive");
  return {v[0], v[1], v[2], v[3]};
}

// CullNet's patches: size x size, the mask's box grown by `padding` on each side.
static render::PatchOptions patch_options(int size, double padding) {
  if (!(padding >= 0 && padding <= 1))
    throw std::invalid_argument("PoseEstimator: patch padding must be in [0, 1], got " +
                                std::to_string(padding));
  render::PatchOptions po;
  po.size = size;
  po.padding = padding;
  return po;
}

struct PoseEstimator::Impl {
  PoseEstimatorOptions options;
  std::shared_ptr<KpnProposer> kpn;
  nn::models::LoadedNetwork cullnet;
  pose::Mesh mesh;
  pose::ModelInfo info;
  double bias = 0;
  render::PatchExtractor patches;
  render::Mask mask;
  nn::Tensor patch_batch;
  // make_patches' threads 1.. (thread 0 uses `patches` and `mask`): each its own
  // rasteriser buffers and mask, copies of `patches`.
  std::vector<render::PatchExtractor> lane_patches;
  std::vector<render::Mask> lane_masks;
  // The shift views' hypotheses of the last estimate (pipeline/shift_views.h).
  std::vector<std::vector<PoseHypothesis>> views;

  // Step 2 on the KPN's last run, then the zoom pass when it is on (pipeline/zoom_window.h).
  // *first_top: the first pass's top KPN confidence (-1 without a proposal), the detection
  // score whose threshold was measured (docs/accuracy.md, "Not found").
  std::vector<PoseHypothesis> proposals(const render::Image& image, const pose::Intrinsics& K,
                                        int k, EstimateTimings& t, double* first_top) {
    std::vector<PoseHypothesis> hyps =
        kpn->hypotheses(K, k, options.class_id, info.keypoints, options.refine, &t);
    double top = -1;
    for (const PoseHypothesis& h : hyps)
      if (h.valid) top = std::max(top, h.kpn_confidence);
    if (first_top) *first_top = top;
    // Each zoom pass cuts its window around the previous pass's best proposal.
    ImageWindow last{0, 0, static_cast<double>(image.width), static_cast<double>(image.height)};
    for (int pass = 0; pass < options.zoom.passes; ++pass) {
      ImageWindow w;
      if (hyps.empty() || !hyps[0].valid ||
          !zoom_window(hyps[0].keypoints, image.width, image.height, options.zoom, &w))
        break;
      std::vector<PoseHypothesis> zoomed = kpn->window_hypotheses(
          image, w, K, k, options.class_id, info.keypoints, options.refine, &t);
      if (zoomed.empty()) break;
      hyps = std::move(zoomed);
      last = w;
    }
    // The shift views of the last pass's window (pipeline/shift_views.h): each view's
    // kShiftViewCandidates most confident proposals (whatever k is), a counterpart counting
    // within one finest cell of that window.
    if (options.zoom.shift_views > 1 && !hyps.empty()) {
      const int64_t S = kpn->input_size();
      views.resize(static_cast<size_t>(options.zoom.shift_views - 1));
      for (int v = 1; v < options.zoom.shift_views; ++v)
        views[static_cast<size_t>(v - 1)] =
            kpn->window_hypotheses(image, shifted_window(last, S, v), K, kShiftViewCandidates,
                                   options.class_id, info.keypoints, options.refine, &t);
      const auto t0 = Clock::now();
      const double radius = kFinestCellPx * std::max(last.width, last.height) / S;
      average_shift_views(hyps, views, radius, K, info.keypoints, options.refine);
      t.epnp += ms_since(t0);
    }
    return hyps;
  }

  Impl(std::shared_ptr<KpnProposer> shared_kpn, const std::string& cull_path,
       const std::string& mesh_path, const PoseEstimatorOptions& o)
      : options(o),
        kpn(std::move(shared_kpn)),
        patches(patch_options(o.patch_size, o.patch_padding)) {
    if (o.k < 1)
      throw std::invalid_argument("PoseEstimator: k must be >= 1, got " + std::to_string(o.k));
    if (!kpn) throw std::invalid_argument("PoseEstimator: no KPN given");
    if (o.obj_id > 0)
      options.class_id = kpn->class_of(o.obj_id, o.class_id);
    else if (kpn->classes() <= 1)
      options.class_id = 0;  // one object; a dataset's class index of it does not matter
    if (options.class_id < 0 || options.class_id >= std::max(1, kpn->classes()))
      throw std::invalid_argument("PoseEstimator: class " + std::to_string(options.class_id) +
                                  " of a KPN with " + std::to_string(kpn->classes()) +
                                  " classes (" + kpn->path() + ")");
    if (!std::isfinite(o.min_confidence))
      throw std::invalid_argument("PoseEstimator: min_confidence must be a number");
    check_zoom_options(o.zoom);
    if (o.zoom.fill == kZoomAuto) options.zoom.fill = kpn->trained_zoom_fill();  // 0: off
    if (o.use_cullnet) {
      if (cull_path.empty())
        throw std::invalid_argument("PoseEstimator: no CullNet weights given (use_cullnet)");
      cullnet = nn::models::load_network(cull_path);
      if (!cullnet.cullnet)
        throw std::invalid_argument(cull_path + ": holds a '" + cullnet.arch() +
                                    "' network, not CullNet");
      if (cullnet.cullnet->config().in_channels != 4)
        throw std::invalid_argument(cull_path + ": CullNet must take 4 input channels");
      options.patch_padding = nn::models::patch_padding_from_metadata(cullnet.metadata, cull_path);
      patches = render::PatchExtractor(patch_options(
          static_cast<int>(cullnet.cullnet->config().input_size), options.patch_padding));
    }
    mesh = pose::load_mesh(mesh_path, o.mesh_scale);
    info = pose::compute_model_info(mesh);
    if (!o.bias_file.empty()) bias = pose::load_bias(o.bias_file).z_offset;
  }
};

PoseEstimator::PoseEstimator(const std::string& kpn_weights, const std::string& cullnet_weights,
                             const std::string& mesh_path, const PoseEstimatorOptions& options)
    : impl_(std::make_unique<Impl>(std::make_shared<KpnProposer>(kpn_weights), cullnet_weights,
                                   mesh_path, options)) {}
PoseEstimator::PoseEstimator(std::shared_ptr<KpnProposer> kpn, const std::string& cullnet_weights,
                             const std::string& mesh_path, const PoseEstimatorOptions& options)
    : impl_(std::make_unique<Impl>(std::move(kpn), cullnet_weights, mesh_path, options)) {}
PoseEstimator::~PoseEstimator() = default;
PoseEstimator::PoseEstimator(PoseEstimator&&) noexcept = default;
PoseEstimator& PoseEstimator::operator=(PoseEstimator&&) noexcept = default;

const PoseEstimatorOptions& PoseEstimator::options() const {
  return impl_->options;
}
double PoseEstimator::bias_offset() const {
  return impl_->bias;
}
double PoseEstimator::object_diameter() const {
  return impl_->info.diameter;
}
const Eigen::Matrix3Xd& PoseEstimator::model_keypoints() const {
  return impl_->info.keypoints;
}
int64_t PoseEstimator::kpn_input_size() const {
  return impl_->kpn->input_size();
}
KpnProposer& PoseEstimator::kpn() {
  return *impl_->kpn;
}
const pose::Mesh& PoseEstimator::mesh() const {
  return impl_->mesh;
}

static void check_input(const render::Image& image, const pose::Intrinsics& K) {
  if (image.empty() || image.channels != 3)
    throw std::invalid_argument("PoseEstimator: expected an RGB image, got " +
                                std::to_string(image.width) + "x" + std::to_string(image.height) +
                                "x" + std::to_string(image.channels));
  if (!(K.fx > 0) || !(K.fy > 0) || !std::isfinite(K.fx) || !std::isfinite(K.fy) ||
      !std::isfinite(K.cx) || !std::isfinite(K.cy))
    throw std::invalid_argument("PoseEstimator: intrinsics must be finite with fx, fy > 0");
}

std::vector<PoseHypothesis> PoseEstimator::propose(const render::Image& image,
                                                   const pose::Intrinsics& K, int k,
                                                   EstimateTimings* timings) {
  check_input(image, K);
  Impl& m = *impl_;
  EstimateTimings local;
  EstimateTimings& t = timings ? *timings : local;
  m.kpn->run(image, &t);  // 1. the KPN forward
  // 2. Top-k cells of this object's class, keypoints in image pixels, EPnP (and the zoom).
  return m.proposals(image, K, k, t, nullptr);
}

std::vector<PoseHypothesis> PoseEstimator::propose_from_kpn(const render::Image& image,
                                                            const pose::Intrinsics& K, int k,
                                                            EstimateTimings* timings) {
  check_input(image, K);
  EstimateTimings local;
  return impl_->proposals(image, K, k, timings ? *timings : local, nullptr);
}

const nn::Tensor& PoseEstimator::make_patches(const render::Image& image, const pose::Intrinsics& K,
                                              std::vector<PoseHypothesis>& hyps,
                                              EstimateTimings* timings,
                                              const std::vector<render::CropJitter>* jitter) {
  check_input(image, K);
  if (jitter != nullptr && jitter->size() != hyps.size())
    throw std::invalid_argument("PoseEstimator::make_patches: " + std::to_string(jitter->size()) +
                                " crop jitters for " + std::to_string(hyps.size()) + " hypotheses");
  Impl& m = *impl_;
  EstimateTimings local;
  EstimateTimings& t = timings ? *timings : local;
  const int size = m.patches.options().size;
  m.patch_batch.resize(nn::Shape{static_cast<int64_t>(hyps.size()), 4, size, size});
  // The mask may continue up to one image size beyond the edge (render/patch.h).
  const render::PixelBox limit{-image.width, -image.height, 2 * image.width, 2 * image.height};
  // The hypotheses side by side on the threads, each with its own rasteriser and mask
  // (a mask and a crop per pose are 40 % of the eval's time outside the networks at k = 16:
  // docs/benchmarks.md). Each patch depends on its pose alone: the same with any threads.
  const int threads = omp_in_parallel()
                          ? 1
                          : static_cast<int>(std::min<int64_t>(omp_get_max_threads(),
                                                               static_cast<int64_t>(hyps.size())));
  if (threads > 1 && m.lane_patches.size() + 1 < static_cast<size_t>(threads)) {
    m.lane_patches.resize(static_cast<size_t>(threads - 1), m.patches);
    m.lane_masks.resize(static_cast<size_t>(threads - 1));
  }
  std::vector<double> mask_ms(static_cast<size_t>(std::max(threads, 1)), 0.0);
  std::vector<double> patch_ms(mask_ms.size(), 0.0);
  std::vector<std::exception_ptr> errors(mask_ms.size());
  const auto wall0 = Clock::now();
#pragma omp parallel for num_threads(std::max(threads, 1)) schedule(dynamic) if (threads > 1)
  for (size_t i = 0; i < hyps.size(); ++i) {
    const int lane = omp_get_thread_num();
    render::PatchExtractor& px =
        lane == 0 ? m.patches : m.lane_patches[static_cast<size_t>(lane - 1)];
    render::Mask& mask = lane == 0 ? m.mask : m.lane_masks[static_cast<size_t>(lane - 1)];
    float* out = m.patch_batch.data() + static_cast<int64_t>(i) * 4 * size * size;
    try {
      auto t0 = Clock::now();
      if (hyps[i].valid)
        px.rasterizer().rasterize_footprint(m.mesh, K, hyps[i].pose, limit, mask);
      else
        mask.reset(render::PixelBox{});
      mask_ms[static_cast<size_t>(lane)] += ms_since(t0);
      t0 = Clock::now();
      const render::PatchInfo pi =
          px.make_patch(image, mask, out, jitter ? (*jitter)[i] : render::CropJitter{});
      hyps[i].mask_empty = pi.status != render::PatchStatus::kOk;
      if (hyps[i].mask_empty) std::fill(out, out + 4 * size * size, 0.f);
      patch_ms[static_cast<size_t>(lane)] += ms_since(t0);
    } catch (...) {
      errors[static_cast<size_t>(lane)] = std::current_exception();
    }
  }
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
  // The loop's wall time, split between masks and patches as the threads' times are.
  double masks = 0, crops = 0;
  for (size_t l = 0; l < mask_ms.size(); ++l) masks += mask_ms[l], crops += patch_ms[l];
  const double wall = ms_since(wall0);
  t.masks = masks + crops > 0 ? wall * masks / (masks + crops) : 0;
  t.patches = wall - t.masks;
  return m.patch_batch;
}

void PoseEstimator::score(const render::Image& image, const pose::Intrinsics& K,
                          std::vector<PoseHypothesis>& hyps, EstimateTimings* timings) {
  Impl& m = *impl_;
  if (!m.cullnet.cullnet)
    throw std::logic_error("PoseEstimator::score: constructed without CullNet");
  EstimateTimings local;
  EstimateTimings& t = timings ? *timings : local;
  if (hyps.empty()) return;
  const nn::Tensor& batch = make_patches(image, K, hyps, &t);
  const auto t0 = Clock::now();
  const nn::Tensor& s = m.cullnet.cullnet->forward(batch);
  t.cullnet = ms_since(t0);
  for (size_t i = 0; i < hyps.size(); ++i)
    hyps[i].cullnet_confidence =
        (hyps[i].valid && !hyps[i].mask_empty) ? s[static_cast<int64_t>(i)] : 0.0;
}

PoseEstimate PoseEstimator::estimate(const render::Image& image, const pose::Intrinsics& K) {
  check_input(image, K);
  const auto t0 = Clock::now();
  EstimateTimings kpn_time;
  impl_->kpn->run(image, &kpn_time);
  PoseEstimate e = estimate_from_kpn(image, K);
  // The image's forward, besides the zoom passes' and shift views' that proposals() counted.
  e.timings.resize += kpn_time.resize, e.timings.kpn += kpn_time.kpn;
  e.timings.total = ms_since(t0);
  return e;
}

PoseEstimate PoseEstimator::estimate_from_kpn(const render::Image& image,
                                              const pose::Intrinsics& K) {
  check_input(image, K);
  Impl& m = *impl_;
  const auto t0 = Clock::now();
  PoseEstimate e;
  double first_top = -1;
  e.hypotheses = m.proposals(image, K, m.options.k, e.timings, &first_top);
  if (m.options.use_cullnet) score(image, K, e.hypotheses, &e.timings);
  // Ranking: CullNet's estimate of the calibrated confidence, or the KPN's confidence
  // (the argmax baseline; the proposals already come in that order). Failed poses go last.
  auto key = [&](const PoseHypothesis& h) {
    return m.options.use_cullnet ? h.cullnet_confidence : h.kpn_confidence;
  };
  std::stable_sort(e.hypotheses.begin(), e.hypotheses.end(),
                   [&](const PoseHypothesis& a, const PoseHypothesis& b) {
                     if (a.valid != b.valid) return a.valid;
                     return key(a) > key(b);
                   });
  for (auto& h : e.hypotheses)
    if (h.valid) h.pose.t.z() += m.bias;  // Sec. 3.4 bias correction (0 without a file)
  // 6. "Not found": the detection score below the threshold (NaN counts as below). The
  // KPN's is its most confident valid cell's on the whole image (the first pass).
  if (e.has_pose())
    e.detection_score = m.options.detect_by == DetectionScore::kKpn ? first_top : key(e.best());
  e.below_threshold = e.has_pose() && !(e.detection_score >= m.options.min_confidence);
  e.timings.total = ms_since(t0);
  return e;
}

}  // namespace cullnet::pipeline
