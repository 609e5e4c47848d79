#include "pipeline/shift_views.h"

#include <limits>
#include <stdexcept>
#include <string>

#include "pose/epnp.h"

namespace cullnet::pipeline {

ImageWindow shifted_window(const ImageWindow& window, int64_t input_size, int v) {
  // Halves of a cell, in x and y: the grid's other three phases first, then the rest of
  // the 3 x 3 neighbourhood.
  static constexpr int kHalves[8][2] = {{1, 0},  {0, 1},   {1, 1},  {-1, 0},
                                        {0, -1}, {-1, -1}, {1, -1}, {-1, 1}};
  if (v < 1 || v >= kMaxShiftViews)
    throw std::invalid_argument("shift view must be in [1, " + std::to_string(kMaxShiftViews - 1) +
                                "], got " + std::to_string(v));
  if (input_size < 1)
    throw std::invalid_argument("shift view: input size must be >= 1, got " +
                                std::to_string(input_size));
  const double half_cell = 0.5 * kFinestCellPx / static_cast<double>(input_size);
  ImageWindow w = window;
  w.x0 += kHalves[v - 1][0] * half_cell * window.width;
  w.y0 += kHalves[v - 1][1] * half_cell * window.height;
  return w;
}

int average_shift_views(std::vector<PoseHypothesis>& hyps,
                        const std::vector<std::vector<PoseHypothesis>>& views, double radius_px,
                        const pose::Intrinsics& K, const Eigen::Matrix3Xd& model_keypoints,
                        bool refine) {
  pose::EPnPOptions eo;
  eo.refine = refine;
  int averaged = 0;
  for (PoseHypothesis& h : hyps) {
    if (!h.valid) continue;
    Eigen::Matrix2Xd sum = h.keypoints;
    int n = 1;
    for (const std::vector<PoseHypothesis>& view : views) {
      const PoseHypothesis* nearest = nullptr;
      double best = std::numeric_limits<double>::infinity();
      for (const PoseHypothesis& g : view) {
        if (!g.valid || g.keypoints.cols() != h.keypoints.cols()) continue;
        const double d = (g.keypoints - h.keypoints).colwise().norm().mean();
        if (d < best) best = d, nearest = &g;
      }
      if (nearest != nullptr && best < radius_px) sum += nearest->keypoints, ++n;
    }
    if (n == 1) continue;
    const Eigen::Matrix2Xd mean = sum / n;
    const pose::PnPResult r = pose::solve_epnp(K, model_keypoints, mean, eo);
    if (!r.ok) continue;
    h.keypoints = mean;
    h.pose = r.pose;
    ++averaged;
  }
  return averaged;
}

}  // namespace cullnet::pipeline
