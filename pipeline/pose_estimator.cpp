#include "pipeline/pose_estimator.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "data/augment.h"
#include "data/resample.h"
#include "nn/models/network_file.h"
#include "pose/bias_correction.h"
#include "pose/epnp.h"
#include "pose/mesh.h"
#include "pose/model_info.h"
#include "pose/proposals.h"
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

struct PoseEstimator::Impl {
  PoseEstimatorOptions options;
  nn::models::LoadedNetwork kpn, cullnet;
  pose::KpnLayout layout;
  int64_t input_size = 0;
  pose::Mesh mesh;
  pose::ModelInfo info;
  double bias = 0;
  render::PatchExtractor patches;
  render::Mask mask;
  nn::Tensor input, patch_batch;
  render::Image resized;

  Impl(const std::string& kpn_path, const std::string& cull_path, const std::string& mesh_path,
       const PoseEstimatorOptions& o)
      : options(o), patches(render::PatchOptions{o.patch_size}) {
    if (o.k < 1)
      throw std::invalid_argument("PoseEstimator: k must be >= 1, got " + std::to_string(o.k));
    kpn = nn::models::load_network(kpn_path);
    if (!kpn.kpn)
      throw std::invalid_argument(kpn_path + ": holds a '" + kpn.arch() +
                                  "' network, not the keypoint proposal network");
    const auto& kc = kpn.kpn->config();
    layout.num_keypoints = static_cast<int>(kc.keypoints);
    layout.num_classes = static_cast<int>(kc.classes);
    layout.sigmoid_centre = kc.sigmoid_centre;
    input_size = kc.input_size;
    if (kc.keypoints != 9)
      throw std::invalid_argument(kpn_path + ": a KPN with " + std::to_string(kc.keypoints) +
                                  " keypoints; the pipeline uses the 9 of pose/keypoints.h");
    if (o.use_cullnet) {
      if (cull_path.empty())
        throw std::invalid_argument("PoseEstimator: no CullNet weights given (use_cullnet)");
      cullnet = nn::models::load_network(cull_path);
      if (!cullnet.cullnet)
        throw std::invalid_argument(cull_path + ": holds a '" + cullnet.arch() +
                                    "' network, not CullNet");
      if (cullnet.cullnet->config().in_channels != 4)
        throw std::invalid_argument(cull_path + ": CullNet must take 4 input channels");
      render::PatchOptions po;
      po.size = static_cast<int>(cullnet.cullnet->config().input_size);
      patches = render::PatchExtractor(po);
    }
    mesh = pose::load_mesh(mesh_path, o.mesh_scale);
    info = pose::compute_model_info(mesh);
    if (!o.bias_file.empty()) bias = pose::load_bias(o.bias_file).z_offset;
  }
};

PoseEstimator::PoseEstimator(const std::string& kpn_weights, const std::string& cullnet_weights,
                             const std::string& mesh_path, const PoseEstimatorOptions& options)
    : impl_(std::make_unique<Impl>(kpn_weights, cullnet_weights, mesh_path, options)) {}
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
  return impl_->input_size;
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
  const int S = static_cast<int>(m.input_size);
  EstimateTimings local;
  EstimateTimings& t = timings ? *timings : local;

  // 1. The image at the network input (pixel centres aligned), as (1, 3, S, S) in [0, 1].
  auto t0 = Clock::now();
  m.resized = data::resize_bilinear(image, S, S);
  const data::ImageTransform T = data::resize_transform(image.width, image.height, S, S);
  m.input.resize(nn::Shape{1, 3, S, S});
  float* x = m.input.data();
  const int64_t plane = static_cast<int64_t>(S) * S;
  for (int64_t p = 0; p < plane; ++p)
    for (int c = 0; c < 3; ++c)
      x[c * plane + p] = m.resized.data[static_cast<size_t>(p * 3 + c)] / 255.f;
  t.resize = ms_since(t0);

  t0 = Clock::now();
  const auto outs = m.kpn.kpn->forward(m.input);
  t.kpn = ms_since(t0);

  // 2. Top-k cells by confidence, keypoints mapped back to image pixels, EPnP.
  t0 = Clock::now();
  std::vector<pose::ScaleOutput> scales;
  for (const nn::Tensor* o : outs)
    scales.push_back({o->data(), static_cast<int>(o->h()), static_cast<int>(o->w())});
  pose::DecodeOptions d;
  d.image_width = d.image_height = S;
  d.top_k = k;
  d.per_class = m.layout.num_classes > 1;
  std::vector<pose::Proposal> props = pose::top_k_proposals(scales, m.layout, d);
  if (d.per_class) {
    props.erase(
        std::remove_if(props.begin(), props.end(),
                       [&](const pose::Proposal& p) { return p.class_id != m.options.class_id; }),
        props.end());
  }
  t.decode = ms_since(t0);

  t0 = Clock::now();
  pose::EPnPOptions eo;
  eo.refine = m.options.refine;
  std::vector<PoseHypothesis> hyps;
  for (const pose::Proposal& p : props) {
    PoseHypothesis h;
    h.kpn_confidence = p.confidence;
    h.scale = p.scale, h.row = p.cell_i, h.col = p.cell_j;
    h.keypoints.resize(2, p.keypoints.cols());
    for (Eigen::Index j = 0; j < p.keypoints.cols(); ++j) {
      h.keypoints(0, j) = (p.keypoints(0, j) - T.bx) / T.sx;
      h.keypoints(1, j) = (p.keypoints(1, j) - T.by) / T.sy;
    }
    const pose::PnPResult r = pose::solve_epnp(K, m.info.keypoints, h.keypoints, eo);
    h.valid = r.ok;
    if (r.ok) h.pose = r.pose;
    hyps.push_back(std::move(h));
  }
  t.epnp = ms_since(t0);
  return hyps;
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
  t.masks = t.patches = 0;
  for (size_t i = 0; i < hyps.size(); ++i) {
    float* out = m.patch_batch.data() + static_cast<int64_t>(i) * 4 * size * size;
    auto t0 = Clock::now();
    if (hyps[i].valid)
      m.patches.rasterizer().rasterize_footprint(m.mesh, K, hyps[i].pose, limit, m.mask);
    else
      m.mask.reset(render::PixelBox{});
    t.masks += ms_since(t0);
    t0 = Clock::now();
    const render::PatchInfo pi =
        m.patches.make_patch(image, m.mask, out, jitter ? (*jitter)[i] : render::CropJitter{});
    hyps[i].mask_empty = pi.status != render::PatchStatus::kOk;
    if (hyps[i].mask_empty) std::fill(out, out + 4 * size * size, 0.f);
    t.patches += ms_since(t0);
  }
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
  Impl& m = *impl_;
  const auto t0 = Clock::now();
  PoseEstimate e;
  e.hypotheses = propose(image, K, m.options.k, &e.timings);
  if (m.options.use_cullnet) score(image, K, e.hypotheses, &e.timings);
  // Ranking: CullNet's estimate of the calibrated confidence, or the KPN's confidence
  // (the argmax baseline; propose() already returns that order). Failed poses go last.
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
  e.timings.total = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  return e;
}

}  // namespace cullnet::pipeline
