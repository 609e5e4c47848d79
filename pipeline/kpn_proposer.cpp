#include "pipeline/kpn_proposer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "data/augment.h"
#include "data/resample.h"
#include "nn/models/network_file.h"
#include "pipeline/zoom_window.h"
#include "pose/epnp.h"
#include "pose/proposals.h"

namespace cullnet::pipeline {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// metadata `object_ids`: "1,5,8", one BOP id (1..999999) per class, all different.
std::vector<int> parse_object_ids(const nn::models::Metadata& m, int classes,
                                  const std::string& path) {
  auto it = m.find("object_ids");
  if (it == m.end()) return {};
  std::vector<int> ids;
  const std::string& text = it->second;
  size_t start = 0;
  while (start <= text.size()) {
    const size_t comma = std::min(text.find(',', start), text.size());
    const std::string item = text.substr(start, comma - start);
    const bool digits =
        !item.empty() && item.size() <= 6 &&
        std::all_of(item.begin(), item.end(), [](char c) { return c >= '0' && c <= '9'; });
    const int id = digits ? std::stoi(item) : 0;
    if (id < 1 || std::find(ids.begin(), ids.end(), id) != ids.end())
      throw std::invalid_argument(path + ": metadata 'object_ids' = '" + text +
                                  "': expected different ids 1..999999 separated by ','");
    ids.push_back(id);
    start = comma + 1;
  }
  if (static_cast<int>(ids.size()) != classes)
    throw std::invalid_argument(path + ": metadata 'object_ids' = '" + text + "' names " +
                                std::to_string(ids.size()) + " objects for " +
                                std::to_string(classes) + " classes");
  return ids;
}

// metadata `zoom_fill`: the median box share of the training images, in (0, 1]; 0 absent.
double parse_zoom_fill_key(const nn::models::Metadata& m, const std::string& path) {
  auto it = m.find("zoom_fill");
  if (it == m.end()) return 0;
  double x = 0;
  try {
    x = parse_zoom_fill(it->second);  // "auto" and "off" are not shares: refused below
  } catch (const std::invalid_argument&) {
    x = -1;
  }
  if (!(x > 0 && x <= 1))
    throw std::invalid_argument(path + ": metadata 'zoom_fill' = '" + it->second +
                                "': expected a share in (0, 1]");
  return x;
}

}  // namespace

struct KpnProposer::Impl {
  std::string path;
  nn::models::LoadedNetwork kpn;
  pose::KpnLayout layout;
  int64_t input_size = 0;
  std::vector<int> object_ids;
  double zoom_fill = 0;
  nn::Tensor input;
  render::Image resized;
  // The last run()'s outputs, copied out of the network so that a zoom pass's forward
  // leaves them for hypotheses(), and the map from image pixels to the input.
  std::array<nn::Tensor, 3> outs;
  data::ImageTransform T;
  bool ran = false;

  // m.resized as the (1, 3, S, S) input in [0, 1].
  void fill_input() {
    const int S = static_cast<int>(input_size);
    input.resize(nn::Shape{1, 3, S, S});
    float* x = input.data();
    const int64_t plane = static_cast<int64_t>(S) * S;
    for (int64_t p = 0; p < plane; ++p)
      for (int c = 0; c < 3; ++c)
        x[c * plane + p] = resized.data[static_cast<size_t>(p * 3 + c)] / 255.f;
  }

  // Step 2 on `out`, an output of the network on an input that T maps image pixels to.
  std::vector<PoseHypothesis> decode(const std::array<const nn::Tensor*, 3>& out,
                                     const data::ImageTransform& to_input,
                                     const pose::Intrinsics& K, int k, int class_id,
                                     const Eigen::Matrix3Xd& model_keypoints, bool refine,
                                     EstimateTimings& t) const;

  explicit Impl(const std::string& p) : path(p) {
    kpn = nn::models::load_network(p);
    if (!kpn.kpn)
      throw std::invalid_argument(p + ": holds a '" + kpn.arch() +
                                  "' network, not the keypoint proposal network");
    const auto& kc = kpn.kpn->config();
    layout.num_keypoints = static_cast<int>(kc.keypoints);
    layout.num_classes = static_cast<int>(kc.classes);
    layout.sigmoid_centre = kc.sigmoid_centre;
    input_size = kc.input_size;
    if (kc.keypoints != 9)
      throw std::invalid_argument(p + ": a KPN with " + std::to_string(kc.keypoints) +
                                  " keypoints; the pipeline uses the 9 of pose/keypoints.h");
    object_ids = parse_object_ids(kpn.metadata, layout.num_classes, p);
    zoom_fill = parse_zoom_fill_key(kpn.metadata, p);
  }
};

KpnProposer::KpnProposer(const std::string& kpn_weights)
    : impl_(std::make_unique<Impl>(kpn_weights)) {}
KpnProposer::~KpnProposer() = default;
KpnProposer::KpnProposer(KpnProposer&&) noexcept = default;
KpnProposer& KpnProposer::operator=(KpnProposer&&) noexcept = default;

int KpnProposer::classes() const {
  return impl_->layout.num_classes;
}
int64_t KpnProposer::input_size() const {
  return impl_->input_size;
}
const std::vector<int>& KpnProposer::object_ids() const {
  return impl_->object_ids;
}
double KpnProposer::trained_zoom_fill() const {
  return impl_->zoom_fill;
}
const std::string& KpnProposer::path() const {
  return impl_->path;
}

int KpnProposer::class_of(int obj_id, int fallback) const {
  const Impl& m = *impl_;
  // A one-class KPN knows one object, whatever id it was rendered under: a KPN trained on
  // `cullnet synth`'s object 1 serves a real dataset's object 5.
  if (m.layout.num_classes <= 1) return 0;
  if (!m.object_ids.empty()) {
    auto it = std::find(m.object_ids.begin(), m.object_ids.end(), obj_id);
    if (it == m.object_ids.end()) {
      std::string known;
      for (int id : m.object_ids) known += (known.empty() ? "" : ", ") + std::to_string(id);
      throw std::invalid_argument(m.path + ": the KPN knows objects " + known + ", not " +
                                  std::to_string(obj_id));
    }
    return static_cast<int>(it - m.object_ids.begin());
  }
  if (fallback < 0 || fallback >= std::max(1, m.layout.num_classes))
    throw std::invalid_argument(m.path + ": class " + std::to_string(fallback) + " of a KPN with " +
                                std::to_string(m.layout.num_classes) + " classes");
  return fallback;
}

void KpnProposer::run(const render::Image& image, EstimateTimings* timings) {
  if (image.empty() || image.channels != 3)
    throw std::invalid_argument("PoseEstimator: expected an RGB image, got " +
                                std::to_string(image.width) + "x" + std::to_string(image.height) +
                                "x" + std::to_string(image.channels));
  Impl& m = *impl_;
  const int S = static_cast<int>(m.input_size);
  EstimateTimings local;
  EstimateTimings& t = timings ? *timings : local;
  // The image at the network input (pixel centres aligned), as (1, 3, S, S) in [0, 1].
  auto t0 = Clock::now();
  m.resized = data::resize_bilinear(image, S, S);
  m.T = data::resize_transform(image.width, image.height, S, S);
  m.fill_input();
  t.resize = ms_since(t0);
  t0 = Clock::now();
  const std::array<const nn::Tensor*, 3> outs = m.kpn.kpn->forward(m.input);
  for (size_t i = 0; i < outs.size(); ++i) {
    m.outs[i].resize(outs[i]->shape());
    std::copy(outs[i]->data(), outs[i]->data() + outs[i]->numel(), m.outs[i].data());
  }
  m.ran = true;
  t.kpn = ms_since(t0);
}

std::vector<PoseHypothesis> KpnProposer::hypotheses(const pose::Intrinsics& K, int k, int class_id,
                                                    const Eigen::Matrix3Xd& model_keypoints,
                                                    bool refine, EstimateTimings* timings) const {
  const Impl& m = *impl_;
  if (!m.ran) throw std::logic_error("KpnProposer::hypotheses before run()");
  EstimateTimings local;
  return m.decode({&m.outs[0], &m.outs[1], &m.outs[2]}, m.T, K, k, class_id, model_keypoints,
                  refine, timings ? *timings : local);
}

std::vector<PoseHypothesis> KpnProposer::window_hypotheses(
    const render::Image& image, const ImageWindow& w, const pose::Intrinsics& K, int k,
    int class_id, const Eigen::Matrix3Xd& model_keypoints, bool refine, EstimateTimings* timings) {
  if (image.empty() || image.channels != 3)
    throw std::invalid_argument("PoseEstimator: expected an RGB image, got " +
                                std::to_string(image.width) + "x" + std::to_string(image.height) +
                                "x" + std::to_string(image.channels));
  if (!(w.width > 0 && w.height > 0 && std::isfinite(w.width) && std::isfinite(w.height) &&
        std::isfinite(w.x0) && std::isfinite(w.y0)))
    throw std::invalid_argument("KpnProposer: zoom window " + std::to_string(w.width) + "x" +
                                std::to_string(w.height) + " at (" + std::to_string(w.x0) + ", " +
                                std::to_string(w.y0) + ") must have a positive, finite size");
  Impl& m = *impl_;
  const int S = static_cast<int>(m.input_size);
  EstimateTimings local;
  EstimateTimings& t = timings ? *timings : local;
  // Input pixel u' samples image pixel u = x0 - 0.5 + (u' + 0.5) w / S (pixel centres at
  // integers): the window's edges map onto the input's, as resize_transform() maps the
  // whole image's. Outside the image: grey, as training's shifted-in pixels.
  auto t0 = Clock::now();
  const data::AxisMap mx{w.width / S, w.x0 - 0.5 + 0.5 * w.width / S};
  const data::AxisMap my{w.height / S, w.y0 - 0.5 + 0.5 * w.height / S};
  if (m.resized.width != S || m.resized.height != S || m.resized.channels != 3)
    m.resized = render::Image(S, S, 3);
  const data::AugmentOptions fill;
  data::resample(image, mx, my, data::Interp::kBilinear, fill.fill, m.resized);
  const data::ImageTransform to_input{1 / mx.a, 1 / my.a, -mx.b / mx.a, -my.b / my.a};
  m.fill_input();
  t.resize += ms_since(t0);
  t0 = Clock::now();
  const std::array<const nn::Tensor*, 3> outs = m.kpn.kpn->forward(m.input);
  t.kpn += ms_since(t0);
  const double decode_before = t.decode, epnp_before = t.epnp;
  std::vector<PoseHypothesis> hyps =
      m.decode(outs, to_input, K, k, class_id, model_keypoints, refine, t);
  t.decode += decode_before, t.epnp += epnp_before;
  for (PoseHypothesis& h : hyps) h.zoomed = true;
  return hyps;
}

std::vector<PoseHypothesis> KpnProposer::Impl::decode(const std::array<const nn::Tensor*, 3>& out,
                                                      const data::ImageTransform& to_input,
                                                      const pose::Intrinsics& K, int k,
                                                      int class_id,
                                                      const Eigen::Matrix3Xd& model_keypoints,
                                                      bool refine, EstimateTimings& t) const {
  const int S = static_cast<int>(input_size);
  // Top-k cells by confidence (k per class with several classes: those of class_id).
  auto t0 = Clock::now();
  std::vector<pose::ScaleOutput> scales;
  for (const nn::Tensor* o : out)
    scales.push_back({o->data(), static_cast<int>(o->h()), static_cast<int>(o->w())});
  pose::DecodeOptions d;
  d.image_width = d.image_height = S;
  d.top_k = k;
  d.per_class = layout.num_classes > 1;
  std::vector<pose::Proposal> props = pose::top_k_proposals(scales, layout, d);
  if (d.per_class)
    props.erase(std::remove_if(props.begin(), props.end(),
                               [&](const pose::Proposal& p) { return p.class_id != class_id; }),
                props.end());
  t.decode = ms_since(t0);

  // Keypoints back to image pixels, then EPnP.
  t0 = Clock::now();
  pose::EPnPOptions eo;
  eo.refine = refine;
  std::vector<PoseHypothesis> hyps;
  for (const pose::Proposal& p : props) {
    PoseHypothesis h;
    h.kpn_confidence = p.confidence;
    h.scale = p.scale, h.row = p.cell_i, h.col = p.cell_j;
    h.keypoints.resize(2, p.keypoints.cols());
    for (Eigen::Index j = 0; j < p.keypoints.cols(); ++j) {
      h.keypoints(0, j) = (p.keypoints(0, j) - to_input.bx) / to_input.sx;
      h.keypoints(1, j) = (p.keypoints(1, j) - to_input.by) / to_input.sy;
    }
    const pose::PnPResult r = pose::solve_epnp(K, model_keypoints, h.keypoints, eo);
    h.valid = r.ok;
    if (r.ok) h.pose = r.pose;
    hyps.push_back(std::move(h));
  }
  t.epnp = ms_since(t0);
  return hyps;
}

}  // namespace cullnet::pipeline
