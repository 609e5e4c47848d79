#include "pose/proposals.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <stdexcept>
#include <string>
#include <tuple>

namespace cullnet::pose {

namespace {

double sigmoid(double x) {
  return 1.0 / (1.0 + std::exp(-x));
}

void check_scale(const ScaleOutput& s, const KpnLayout& layout, const char* who) {
  if (s.data == nullptr || s.H <= 0 || s.W <= 0) {
    throw std::invalid_argument(std::string(who) + ": empty scale output (H = " +
                                std::to_string(s.H) + ", W = " + std::to_string(s.W) + ")");
  }
  if (layout.num_keypoints <= 0 || layout.num_classes < 0) {
    throw std::invalid_argument(std::string(who) + ": bad layout");
  }
}

void check_image(int w, int h, const char* who) {
  if (w <= 0 || h <= 0) {
    throw std::invalid_argument(std::string(who) + ": image size must be positive (" +
                                std::to_string(w) + " x " + std::to_string(h) + ")");
  }
}

// Value of channel c at cell (i, j): (C, H, W), W fastest.
float at(const ScaleOutput& s, int c, int i, int j) {
  return s.data[(static_cast<size_t>(c) * s.H + i) * s.W + j];
}

double cell_confidence(const ScaleOutput& s, const KpnLayout& L, int i, int j) {
  return sigmoid(at(s, 2 * L.num_keypoints, i, j));
}

// Softmax over the class logits; returns argmax and its probability.
std::pair<int, double> cell_class(const ScaleOutput& s, const KpnLayout& L, int i, int j) {
  if (L.num_classes == 0) return {0, 1.0};
  const int c0 = 2 * L.num_keypoints + 1;
  int best = 0;
  double mx = at(s, c0, i, j);
  for (int c = 1; c < L.num_classes; ++c) {
    if (at(s, c0 + c, i, j) > mx) {
      mx = at(s, c0 + c, i, j);
      best = c;
    }
  }
  double sum = 0;
  for (int c = 0; c < L.num_classes; ++c) sum += std::exp(at(s, c0 + c, i, j) - mx);
  return {best, 1.0 / sum};
}

Proposal make_proposal(const std::vector<ScaleOutput>& scales, const KpnLayout& L,
                       const DecodeOptions& o, int s, int i, int j) {
  Proposal p;
  p.keypoints = decode_cell(scales[s], L, i, j, o.image_width, o.image_height);
  p.confidence = cell_confidence(scales[s], L, i, j);
  std::tie(p.class_id, p.class_score) = cell_class(scales[s], L, i, j);
  p.scale = s;
  p.cell_i = i;
  p.cell_j = j;
  return p;
}

// Ranking key: higher confidence first, then lower scale, then lower cell index.
bool ranks_before(double ca, int sa, int ia, double cb, int sb, int ib) {
  if (ca != cb) return ca > cb;
  if (sa != sb) return sa < sb;
  return ia < ib;
}

}  // namespace

Eigen::Matrix2Xd decode_cell(const ScaleOutput& s, const KpnLayout& L, int i, int j,
                             int image_width, int image_height) {
  check_scale(s, L, "decode_cell");
  check_image(image_width, image_height, "decode_cell");
  if (i < 0 || i >= s.H || j < 0 || j >= s.W) {
    throw std::out_of_range("decode_cell: cell (" + std::to_string(i) + ", " + std::to_string(j) +
                            ") outside " + std::to_string(s.H) + " x " + std::to_string(s.W));
  }
  Eigen::Matrix2Xd kp(2, L.num_keypoints);
  for (int k = 0; k < L.num_keypoints; ++k) {
    double tx = at(s, 2 * k, i, j), ty = at(s, 2 * k + 1, i, j);
    if (k == 0 && L.sigmoid_centre) {  // the centre is squashed into its cell
      tx = sigmoid(tx);
      ty = sigmoid(ty);
    }
    kp(0, k) = (tx + j) / s.W * image_width;
    kp(1, k) = (ty + i) / s.H * image_height;
  }
  return kp;
}

std::vector<Proposal> decode_all_proposals(const std::vector<ScaleOutput>& scales,
                                           const KpnLayout& layout, const DecodeOptions& options) {
  check_image(options.image_width, options.image_height, "decode_all_proposals");
  std::vector<Proposal> all;
  for (int s = 0; s < static_cast<int>(scales.size()); ++s) {
    check_scale(scales[s], layout, "decode_all_proposals");
    for (int i = 0; i < scales[s].H; ++i) {
      for (int j = 0; j < scales[s].W; ++j) {
        all.push_back(make_proposal(scales, layout, options, s, i, j));
      }
    }
  }
  return all;
}

std::vector<Proposal> select_top_k(std::vector<Proposal> p, const DecodeOptions& options) {
  if (options.top_k < 0) throw std::invalid_argument("select_top_k: top_k must be >= 0");
  std::stable_sort(p.begin(), p.end(), [](const Proposal& a, const Proposal& b) {
    return ranks_before(a.confidence, a.scale, a.cell_i * 1000003 + a.cell_j, b.confidence, b.scale,
                        b.cell_i * 1000003 + b.cell_j);
  });
  std::vector<Proposal> kept;
  std::map<int, int> per_class_count;
  for (Proposal& q : p) {
    if (options.per_class) {
      if (per_class_count[q.class_id]++ < options.top_k) kept.push_back(std::move(q));
    } else if (static_cast<int>(kept.size()) < options.top_k) {
      kept.push_back(std::move(q));
    }
  }
  return kept;
}

std::vector<Proposal> top_k_proposals(const std::vector<ScaleOutput>& scales,
                                      const KpnLayout& layout, const DecodeOptions& options) {
  check_image(options.image_width, options.image_height, "top_k_proposals");
  if (options.top_k < 0) throw std::invalid_argument("top_k_proposals: top_k must be >= 0");
  struct Entry {
    double confidence;
    int scale, i, j, class_id;
  };
  std::vector<Entry> entries;
  for (int s = 0; s < static_cast<int>(scales.size()); ++s) {
    check_scale(scales[s], layout, "top_k_proposals");
    for (int i = 0; i < scales[s].H; ++i) {
      for (int j = 0; j < scales[s].W; ++j) {
        const int cls = options.per_class ? cell_class(scales[s], layout, i, j).first : 0;
        entries.push_back({cell_confidence(scales[s], layout, i, j), s, i, j, cls});
      }
    }
  }
  auto before = [](const Entry& a, const Entry& b) {
    return ranks_before(a.confidence, a.scale, a.i * 1000003 + a.j, b.confidence, b.scale,
                        b.i * 1000003 + b.j);
  };
  std::vector<Proposal> kept;
  if (!options.per_class) {
    const size_t k = std::min(entries.size(), static_cast<size_t>(options.top_k));
    std::partial_sort(entries.begin(), entries.begin() + static_cast<long>(k), entries.end(),
                      before);
    for (size_t e = 0; e < k; ++e) {
      kept.push_back(
          make_proposal(scales, layout, options, entries[e].scale, entries[e].i, entries[e].j));
    }
    return kept;
  }
  std::sort(entries.begin(), entries.end(), before);
  std::map<int, int> count;
  for (const Entry& e : entries) {
    if (count[e.class_id]++ < options.top_k) {
      kept.push_back(make_proposal(scales, layout, options, e.scale, e.i, e.j));
    }
  }
  return kept;
}

ScaleTargets make_scale_targets(const Eigen::Matrix2Xd& keypoints, int class_id, int H, int W,
                                int image_width, int image_height) {
  check_image(image_width, image_height, "make_scale_targets");
  if (H <= 0 || W <= 0) throw std::invalid_argument("make_scale_targets: empty grid");
  if (keypoints.cols() == 0 || !keypoints.allFinite()) {
    throw std::invalid_argument("make_scale_targets: keypoints empty or not finite");
  }
  ScaleTargets t;
  t.H = H;
  t.W = W;
  t.class_id = class_id;
  t.mask.assign(static_cast<size_t>(H) * W, 0.f);
  // Grid coordinates of every keypoint (inverse of the pixel map of the decoding).
  Eigen::Matrix2Xd g(2, keypoints.cols());
  g.row(0) = keypoints.row(0) * (static_cast<double>(W) / image_width);
  g.row(1) = keypoints.row(1) * (static_cast<double>(H) / image_height);
  const double gx = g(0, 0), gy = g(1, 0);
  if (!(gx >= 0 && gx < W && gy >= 0 && gy < H)) return t;  // centre outside the image
  t.has_cell = true;
  t.cell_j = static_cast<int>(std::floor(gx));
  t.cell_i = static_cast<int>(std::floor(gy));
  t.mask[static_cast<size_t>(t.cell_i) * W + t.cell_j] = 1.f;
  t.offsets = g;
  t.offsets.row(0).array() -= t.cell_j;
  t.offsets.row(1).array() -= t.cell_i;
  return t;
}

std::vector<float> confidence_targets(const ScaleOutput& scale, const KpnLayout& layout,
                                      const Eigen::Matrix2Xd& truth, int image_width,
                                      int image_height, const ConfidenceParams& params) {
  check_scale(scale, layout, "confidence_targets");
  if (truth.cols() != layout.num_keypoints) {
    throw std::invalid_argument("confidence_targets: " + std::to_string(truth.cols()) +
                                " ground-truth keypoints, layout has " +
                                std::to_string(layout.num_keypoints));
  }
  std::vector<float> out(static_cast<size_t>(scale.H) * scale.W);
  for (int i = 0; i < scale.H; ++i) {
    for (int j = 0; j < scale.W; ++j) {
      const Eigen::Matrix2Xd p = decode_cell(scale, layout, i, j, image_width, image_height);
      out[static_cast<size_t>(i) * scale.W + j] =
          static_cast<float>(confidence_target(p, truth, params));
    }
  }
  return out;
}

}  // namespace cullnet::pose
