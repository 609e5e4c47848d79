#include "pipeline/kpn_loss.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>
#include <string>
#include <tuple>

#include "pose/confidence.h"

namespace cullnet::pipeline {
namespace {

template <class T>
T sigmoid(T x) {
  return T(1) / (T(1) + std::exp(-x));
}

int64_t channels_of(int64_t keypoints, int64_t C) {
  return C - 2 * keypoints - 1;
}

}  // namespace

KpnLoss::KpnLoss(const KpnLossOptions& options) : options_(options) {
  set_stage(options.stage);
  if (options.cell_radius < 0)
    throw std::invalid_argument("KPN loss: cell radius must be >= 0, got " +
                                std::to_string(options.cell_radius));
  if (options.cell_radius > 0 && options.sigmoid_centre)
    throw std::invalid_argument(
        "KPN loss: neighbour cells (cell radius " + std::to_string(options.cell_radius) +
        ") predict a centre outside themselves, which the sigmoid centre offset cannot; "
        "use the free (linear) centre offset");
}

void KpnLoss::set_stage(int stage) {
  if (stage != 1 && stage != 2)
    throw std::invalid_argument("KPN loss stage must be 1 or 2, got " + std::to_string(stage));
  options_.stage = stage;
}

Eigen::Matrix2Xd KpnLoss::decode(const nn::Tensor& output, int64_t n, int64_t i, int64_t j,
                                 double cell, int64_t K) const {
  const int64_t C = output.c(), G = output.h(), plane = G * G;
  const float* o = output.data() + n * C * plane + i * G + j;
  Eigen::Matrix2Xd predicted(2, K);
  for (int64_t k = 0; k < K; ++k) {
    double x = o[(2 * k) * plane], y = o[(2 * k + 1) * plane];
    if (k == 0 && options_.sigmoid_centre) x = sigmoid(x), y = sigmoid(y);  // the centre's
    predicted(0, k) = (static_cast<double>(j) + x) * cell;
    predicted(1, k) = (static_cast<double>(i) + y) * cell;
  }
  return predicted;
}

KpnScaleTargets KpnLoss::build_targets(const nn::Tensor& output,
                                       const std::vector<std::vector<KpnInstance>>& instances,
                                       int64_t input_size) const {
  nn::require_rank(output, 4, "KPN loss output");
  const int64_t N = output.n(), C = output.c(), G = output.h();
  if (output.w() != G)
    throw nn::ShapeError("KPN loss: output grid must be square, got " + output.shape().str());
  if (static_cast<int64_t>(instances.size()) != N)
    throw std::invalid_argument("KPN loss: " + std::to_string(instances.size()) +
                                " target lists for a batch of " + std::to_string(N));
  if (input_size <= 0 || input_size % G != 0)
    throw std::invalid_argument("KPN loss: input size " + std::to_string(input_size) +
                                " is not a multiple of the grid " + std::to_string(G));
  const double cell = static_cast<double>(input_size) / static_cast<double>(G);  // pixels

  KpnScaleTargets t;
  t.grid = G;
  std::vector<std::vector<Eigen::Matrix2Xd>> truth(static_cast<size_t>(N));  // pixels
  std::map<std::tuple<int64_t, int64_t, int64_t>, size_t> index;             // (n, i, j) -> cells
  for (int64_t n = 0; n < N; ++n) {
    for (const KpnInstance& inst : instances[static_cast<size_t>(n)]) {
      const int64_t K = inst.keypoints.cols();
      if (K < 1 || C < 2 * K + 1)
        throw std::invalid_argument("KPN loss: " + std::to_string(K) +
                                    " keypoints do not fit an output of " + std::to_string(C) +
                                    " channels");
      if (inst.class_id < 0 || (channels_of(K, C) > 0 && inst.class_id >= channels_of(K, C)))
        throw std::invalid_argument("KPN loss: class id " + std::to_string(inst.class_id) +
                                    " outside [0, " + std::to_string(channels_of(K, C)) + ")");
      if (!inst.keypoints.allFinite())
        throw std::invalid_argument("KPN loss: non-finite ground-truth keypoints");
      truth[static_cast<size_t>(n)].push_back(inst.keypoints);
      // Responsible cell: the one containing the projected centre (keypoint 0); with
      // cell_radius r, the cells within r of it too (header comment).
      const double gx = inst.keypoints(0, 0) / cell, gy = inst.keypoints(1, 0) / cell;
      const int64_t j0 = static_cast<int64_t>(std::floor(gx));
      const int64_t i0 = static_cast<int64_t>(std::floor(gy));
      if (i0 < 0 || j0 < 0 || i0 >= G || j0 >= G) continue;  // centre outside the input
      const int64_t r = options_.cell_radius;
      for (int64_t i = std::max<int64_t>(0, i0 - r); i <= std::min(G - 1, i0 + r); ++i) {
        for (int64_t j = std::max<int64_t>(0, j0 - r); j <= std::min(G - 1, j0 + r); ++j) {
          KpnScaleTargets::Cell c;
          c.n = n, c.i = i, c.j = j, c.class_id = inst.class_id;
          c.distance =
              std::hypot(gx - (static_cast<double>(j) + 0.5), gy - (static_cast<double>(i) + 0.5));
          if (i == i0 && j == j0) c.distance = -1;  // the responsible cell wins ties
          c.offsets.resize(2 * K);
          for (int64_t k = 0; k < K; ++k) {
            c.offsets[2 * k] = inst.keypoints(0, k) / cell - static_cast<double>(j);
            c.offsets[2 * k + 1] = inst.keypoints(1, k) / cell - static_cast<double>(i);
          }
          // c^ = eq. 1 averaged over the keypoints, predicted vs ground truth, in
          // pixels.
          c.confidence = pose::keypoint_confidence(decode(output, n, i, j, cell, K), inst.keypoints,
                                                   {options_.alpha, options_.d_th});
          auto [it, fresh] = index.emplace(std::make_tuple(n, i, j), t.cells.size());
          if (fresh)
            t.cells.push_back(std::move(c));
          else if (c.distance <= t.cells[it->second].distance)
            t.cells[it->second] = std::move(c);  // the later one of two equally near
        }
      }
    }
  }
  if (options_.noobj_target == KpnConfidenceTarget::kPaper) {
    // Eq. 6 as the paper writes it: every cell's target is eq. 1 of its own keypoints.
    const int64_t plane = G * G, K = options_.keypoints;
    const pose::ConfidenceParams params{options_.alpha, options_.d_th};
    t.noobj_confidence.assign(static_cast<size_t>(N * plane), 0.f);
    for (int64_t n = 0; n < N; ++n) {
      if (truth[static_cast<size_t>(n)].empty()) continue;
      for (int64_t p = 0; p < plane; ++p) {
        const Eigen::Matrix2Xd predicted = decode(output, n, p / G, p % G, cell, K);
        double c = 0;
        for (const Eigen::Matrix2Xd& g : truth[static_cast<size_t>(n)])
          if (g.cols() == K) c = std::max(c, pose::keypoint_confidence(predicted, g, params));
        t.noobj_confidence[static_cast<size_t>(n * plane + p)] = static_cast<float>(c);
      }
    }
  }
  return t;
}

template <class T>
double kpn_scale_loss(const T* out, int64_t N, int64_t C, int64_t G, int64_t keypoints,
                      const KpnScaleTargets& targets, const KpnLossOptions& options, T* grad,
                      KpnLossTerms* terms) {
  const int64_t plane = G * G;
  const int64_t classes = channels_of(keypoints, C);
  const int64_t conf_ch = 2 * keypoints;
  const bool stage2 = options.stage >= 2;
  if (grad != nullptr)
    for (int64_t q = 0; q < N * C * plane; ++q) grad[q] = T(0);

  const int64_t n_resp = static_cast<int64_t>(targets.cells.size());
  const int64_t n_noobj = N * plane - n_resp;
  std::vector<uint8_t> responsible(static_cast<size_t>(N * plane), 0);
  for (const auto& c : targets.cells)
    responsible[static_cast<size_t>(c.n * plane + c.i * G + c.j)] = 1;

  // Eq. 6, no-object part: every non-responsible cell's confidence towards c^(b): 0
  // (kZero), or the detached eq. 1 of its own keypoints (kPaper, built with the targets).
  const bool paper = !targets.noobj_confidence.empty();
  if (paper && static_cast<int64_t>(targets.noobj_confidence.size()) != N * plane)
    throw std::invalid_argument("KPN loss: no-object targets for another output size");
  double noobj = 0;
  if (n_noobj > 0) {
    const double w = options.lambda_noobj / static_cast<double>(n_noobj);
    for (int64_t n = 0; n < N; ++n) {
      for (int64_t p = 0; p < plane; ++p) {
        if (responsible[static_cast<size_t>(n * plane + p)]) continue;
        const int64_t q = (n * C + conf_ch) * plane + p;
        const T s = sigmoid(out[q]);
        const T c_b =
            paper ? static_cast<T>(targets.noobj_confidence[static_cast<size_t>(n * plane + p)])
                  : T(0);
        const T d = s - c_b;
        noobj += static_cast<double>(d * d);
        if (grad != nullptr && stage2) grad[q] = T(2 * w) * d * s * (T(1) - s);
      }
    }
    noobj /= static_cast<double>(n_noobj);
  }

  double pt = 0, obj = 0, id = 0;
  if (n_resp > 0) {
    const double inv = 1.0 / static_cast<double>(n_resp);
    for (const auto& c : targets.cells) {
      const int64_t base = c.n * C * plane + c.i * G + c.j;
      // Eq. 5: keypoint offsets (sigmoid on the centre's).
      for (int64_t m = 0; m < 2 * keypoints; ++m) {
        const int64_t q = base + m * plane;
        const bool squashed = m < 2 && options.sigmoid_centre;
        const T x = squashed ? sigmoid(out[q]) : out[q];
        const T d = x - static_cast<T>(c.offsets[m]);
        pt += static_cast<double>(d * d);
        if (grad != nullptr) {
          const T g = T(2 * options.lambda_pt * inv) * d;
          grad[q] = squashed ? g * x * (T(1) - x) : g;
        }
      }
      // Eq. 6, object part: towards the detached target c^.
      {
        const int64_t q = base + conf_ch * plane;
        const T s = sigmoid(out[q]);
        const T d = s - static_cast<T>(c.confidence);
        obj += static_cast<double>(d * d);
        if (grad != nullptr && stage2)
          grad[q] = T(2 * options.lambda_obj * inv) * d * s * (T(1) - s);
      }
      // Eq. 7: softmax cross-entropy of the class scores.
      if (classes > 0) {
        const int64_t q0 = base + (conf_ch + 1) * plane;
        T mx = out[q0];
        for (int64_t k = 1; k < classes; ++k) mx = std::max(mx, out[q0 + k * plane]);
        T sum = 0;
        for (int64_t k = 0; k < classes; ++k) sum += std::exp(out[q0 + k * plane] - mx);
        const T log_z = mx + std::log(sum);
        id += static_cast<double>(log_z - out[q0 + c.class_id * plane]);
        if (grad != nullptr) {
          for (int64_t k = 0; k < classes; ++k) {
            const T p = std::exp(out[q0 + k * plane] - log_z);
            grad[q0 + k * plane] =
                T(options.lambda_id * inv) * (p - (k == c.class_id ? T(1) : T(0)));
          }
        }
      }
    }
    pt *= inv, obj *= inv, id *= inv;
  }

  if (terms != nullptr) {
    terms->keypoints += pt;
    terms->obj += obj;
    terms->noobj += noobj;
    terms->id += id;
    terms->responsible += n_resp;
  }
  double total = options.lambda_pt * pt + options.lambda_id * id;
  if (stage2) total += options.lambda_obj * obj + options.lambda_noobj * noobj;
  return total;
}

template double kpn_scale_loss<float>(const float*, int64_t, int64_t, int64_t, int64_t,
                                      const KpnScaleTargets&, const KpnLossOptions&, float*,
                                      KpnLossTerms*);
template double kpn_scale_loss<double>(const double*, int64_t, int64_t, int64_t, int64_t,
                                       const KpnScaleTargets&, const KpnLossOptions&, double*,
                                       KpnLossTerms*);

KpnLossTerms KpnLoss::compute(const std::array<const nn::Tensor*, 3>& outputs,
                              const std::vector<std::vector<KpnInstance>>& instances,
                              int64_t input_size) {
  KpnLossTerms terms;
  for (const auto& list : instances)
    for (const auto& inst : list)
      if (inst.keypoints.cols() != options_.keypoints)
        throw std::invalid_argument(
            "KPN loss: an instance with " + std::to_string(inst.keypoints.cols()) +
            " keypoints, the network has " + std::to_string(options_.keypoints));
  for (int s = 0; s < 3; ++s) {
    if (outputs[s] == nullptr) throw std::invalid_argument("KPN loss: null output");
    const nn::Tensor& o = *outputs[s];
    if (o.rank() != 4 || o.c() < 2 * options_.keypoints + 1 || o.n() != outputs[0]->n())
      throw nn::ShapeError(
          "KPN loss: output " + std::to_string(s) + " has shape " + o.shape().str() +
          ", expected (N, >= 2n+1 = " + std::to_string(2 * options_.keypoints + 1) + ", G, G)");
    targets_[s] = build_targets(o, instances, input_size);
    grads_[s].resize(o.shape());
    terms.total += kpn_scale_loss<float>(o.data(), o.n(), o.c(), o.h(), options_.keypoints,
                                         targets_[s], options_, grads_[s].data(), &terms);
  }
  return terms;
}

}  // namespace cullnet::pipeline
