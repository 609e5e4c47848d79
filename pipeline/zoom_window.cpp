#include "pipeline/zoom_window.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "pipeline/shift_views.h"
#include "pose/camera.h"

namespace cullnet::pipeline {

void check_zoom_options(const ZoomOptions& o) {
  if (!(o.fill == kZoomAuto || o.fill == 0 || (o.fill > 0 && o.fill <= 1)))
    throw std::invalid_argument("zoom fill must be auto, 0 (off) or in (0, 1], got " +
                                std::to_string(o.fill));
  if (!(o.max_zoom >= 1 && std::isfinite(o.max_zoom)))
    throw std::invalid_argument("zoom max_zoom must be >= 1, got " + std::to_string(o.max_zoom));
  if (o.passes < 1 || o.passes > 8)
    throw std::invalid_argument("zoom passes must be in [1, 8], got " + std::to_string(o.passes));
  if (o.shift_views < 1 || o.shift_views > kMaxShiftViews)
    throw std::invalid_argument("shift views must be in [1, " + std::to_string(kMaxShiftViews) +
                                "], got " + std::to_string(o.shift_views));
}

double parse_zoom_fill(const std::string& text) {
  if (text == "auto") return kZoomAuto;
  if (text == "off") return 0;
  size_t used = 0;
  double x = 0;
  try {
    x = std::stod(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size() || !(x >= 0 && x <= 1))
    throw std::invalid_argument("zoom '" + text + "': expected auto, off or a share in (0, 1]");
  return x;
}

double median_box_share(const data::Dataset& ds) {
  std::vector<double> shares;
  for (const data::Sample& s : ds.samples)
    for (const data::Instance& inst : s.instances) {
      auto it = ds.objects.find(inst.obj_id);
      if (it == ds.objects.end() || s.width <= 0 || s.height <= 0) continue;
      const Eigen::Matrix2Xd kp = pose::project(s.K, inst.pose, data::bbox_keypoints(it->second));
      if (!kp.allFinite()) continue;
      const Eigen::Vector2d extent = kp.rowwise().maxCoeff() - kp.rowwise().minCoeff();
      shares.push_back(std::max(extent.x() / s.width, extent.y() / s.height));
    }
  if (shares.empty()) return 0;
  const auto mid = shares.begin() + static_cast<std::ptrdiff_t>(shares.size() / 2);
  std::nth_element(shares.begin(), mid, shares.end());
  return *mid;
}

bool zoom_window(const Eigen::Matrix2Xd& keypoints, int width, int height, const ZoomOptions& o,
                 ImageWindow* window) {
  check_zoom_options(o);
  if (o.fill == kZoomAuto)
    throw std::invalid_argument("zoom_window: the automatic fill must be resolved first");
  if (o.fill == 0 || keypoints.cols() == 0 || width <= 0 || height <= 0 || !keypoints.allFinite())
    return false;
  const Eigen::Vector2d lo = keypoints.rowwise().minCoeff(), hi = keypoints.rowwise().maxCoeff();
  const double W = width, H = height;
  // s: the window's side over the image's, the same on both axes (the aspect ratio kept).
  const double s = std::max({(hi.x() - lo.x()) / W, (hi.y() - lo.y()) / H, 0.0}) / o.fill;
  const double s_min = 1 / o.max_zoom;
  if (!(s < 1)) return false;
  const double side = std::max(s, s_min);
  // Pixel centres at integers: the box's centre in edge coordinates is +0.5.
  const Eigen::Vector2d c = 0.5 * (lo + hi) + Eigen::Vector2d::Constant(0.5);
  window->width = side * W;
  window->height = side * H;
  window->x0 = c.x() - 0.5 * window->width;
  window->y0 = c.y() - 0.5 * window->height;
  return true;
}

}  // namespace cullnet::pipeline
