#include "pipeline/kpn_decode.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace cullnet::pipeline {
namespace {

double sigmoid(double x) {
  return 1.0 / (1.0 + std::exp(-x));
}

void check(const nn::Tensor& o, int64_t keypoints) {
  nn::require_rank(o, 4, "KPN output");
  if (o.c() < 2 * keypoints + 1 || o.h() != o.w())
    throw nn::ShapeError("KPN output " + o.shape().str() + " does not fit " +
                         std::to_string(keypoints) + " keypoints (N, >= 2n+1, G, G)");
}

}  // namespace

KpnProposal decode_cell(const nn::Tensor& o, int64_t n, int64_t keypoints, int64_t input_size,
                        int64_t row, int64_t col) {
  check(o, keypoints);
  const int64_t C = o.c(), G = o.h(), plane = G * G;
  const double cell = static_cast<double>(input_size) / static_cast<double>(G);
  const float* p = o.data() + n * C * plane + row * G + col;
  KpnProposal r;
  r.row = static_cast<int>(row), r.col = static_cast<int>(col);
  r.keypoints.resize(2, keypoints);
  for (int64_t k = 0; k < keypoints; ++k) {
    double x = p[(2 * k) * plane], y = p[(2 * k + 1) * plane];
    if (k == 0) x = sigmoid(x), y = sigmoid(y);
    r.keypoints(0, k) = (static_cast<double>(col) + x) * cell;
    r.keypoints(1, k) = (static_cast<double>(row) + y) * cell;
  }
  r.confidence = sigmoid(p[(2 * keypoints) * plane]);
  const int64_t classes = C - 2 * keypoints - 1;
  if (classes > 0) {
    const float* s = p + (2 * keypoints + 1) * plane;
    double mx = s[0];
    int best = 0;
    for (int64_t c = 1; c < classes; ++c)
      if (s[c * plane] > mx) mx = s[c * plane], best = static_cast<int>(c);
    double z = 0;
    for (int64_t c = 0; c < classes; ++c) z += std::exp(s[c * plane] - mx);
    r.class_id = best;
    r.class_probability = 1.0 / z;
  }
  return r;
}

std::vector<KpnProposal> decode_top_k(const std::array<const nn::Tensor*, 3>& outputs, int64_t n,
                                      int64_t keypoints, int64_t input_size, int k, int class_id) {
  struct Cand {
    float logit;
    int scale;
    int64_t cell;
  };
  std::vector<Cand> cands;
  for (int s = 0; s < 3; ++s) {
    const nn::Tensor& o = *outputs[s];
    check(o, keypoints);
    if (n < 0 || n >= o.n())
      throw nn::ShapeError("KPN decode: image " + std::to_string(n) + " of a batch of " +
                           std::to_string(o.n()));
    const int64_t C = o.c(), plane = o.h() * o.w();
    const int64_t classes = C - 2 * keypoints - 1;
    const float* conf = o.data() + (n * C + 2 * keypoints) * plane;
    for (int64_t q = 0; q < plane; ++q) {
      if (class_id >= 0 && classes > 1) {
        const float* sc = o.data() + (n * C + 2 * keypoints + 1) * plane + q;
        int best = 0;
        for (int64_t c = 1; c < classes; ++c)
          if (sc[c * plane] > sc[best * plane]) best = static_cast<int>(c);
        if (best != class_id) continue;
      }
      cands.push_back({conf[q], s, q});
    }
  }
  // Sigmoid is monotone: rank by the raw logit.
  const size_t want =
      (k <= 0 || static_cast<size_t>(k) > cands.size()) ? cands.size() : static_cast<size_t>(k);
  auto better = [](const Cand& a, const Cand& b) {
    if (a.logit != b.logit) return a.logit > b.logit;
    if (a.scale != b.scale) return a.scale < b.scale;
    return a.cell < b.cell;
  };
  std::partial_sort(cands.begin(), cands.begin() + static_cast<std::ptrdiff_t>(want), cands.end(),
                    better);
  std::vector<KpnProposal> out;
  out.reserve(want);
  for (size_t i = 0; i < want; ++i) {
    const nn::Tensor& o = *outputs[cands[i].scale];
    KpnProposal p =
        decode_cell(o, n, keypoints, input_size, cands[i].cell / o.w(), cands[i].cell % o.w());
    p.scale = cands[i].scale;
    out.push_back(std::move(p));
  }
  return out;
}

}  // namespace cullnet::pipeline
