#include "render/mask_rasterizer.h"

#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

#include "render/clip.h"

namespace cullnet::render {

namespace {

using raster::FixedPoint;
using raster::TriangleSetup;

// Running bounds of the set pixels, window coordinates.
struct Bounds {
  int x0 = 1 << 30, y0 = 1 << 30, x1 = -1, y1 = -1;
  void add_span(int y, int xa, int xb) {
    x0 = std::min(x0, xa);
    x1 = std::max(x1, xb);
    y0 = std::min(y0, y);
    y1 = std::max(y1, y);
  }
};

// Triangles wider than this get per-row spans; narrower ones a per-pixel loop, which is
// cheaper than three divisions per row when a triangle covers a pixel or two.
constexpr int kSpanMinWidth = 8;

// Row y's covered pixels are the x with A_i x + (B_i y + C_i) >= 0 for every edge: a
// lower bound from edges with A_i > 0, an upper bound from A_i < 0, all or nothing when
// A_i == 0 (horizontal edge).
void fill_spans(const TriangleSetup& s, uint8_t* data, int stride, Bounds& bounds) {
  for (int y = s.ymin; y <= s.ymax; ++y) {
    int64_t lo = s.xmin, hi = s.xmax;
    for (int i = 0; i < 3 && lo <= hi; ++i) {
      const int64_t r = s.B[i] * y + s.C[i];
      if (s.A[i] > 0)
        lo = std::max(lo, raster::ceil_div(-r, s.A[i]));
      else if (s.A[i] < 0)
        hi = std::min(hi, raster::floor_div(r, -s.A[i]));
      else if (r < 0)
        hi = lo - 1;
    }
    if (lo > hi) continue;
    std::memset(data + static_cast<size_t>(y) * stride + lo, 1, static_cast<size_t>(hi - lo + 1));
    bounds.add_span(y, static_cast<int>(lo), static_cast<int>(hi));
  }
}

void fill_small(const TriangleSetup& s, uint8_t* data, int stride, Bounds& bounds) {
  for (int y = s.ymin; y <= s.ymax; ++y) {
    int64_t e0 = s.A[0] * s.xmin + s.B[0] * y + s.C[0];
    int64_t e1 = s.A[1] * s.xmin + s.B[1] * y + s.C[1];
    int64_t e2 = s.A[2] * s.xmin + s.B[2] * y + s.C[2];
    uint8_t* row = data + static_cast<size_t>(y) * stride;
    // Branch-free: whether a pixel of a tiny triangle is covered is a coin toss for the
    // branch predictor.
    int first = s.xmax + 1, last = -1;
    for (int x = s.xmin; x <= s.xmax; ++x) {
      const bool covered = (e0 | e1 | e2) >= 0;  // all three non-negative
      row[x] |= static_cast<uint8_t>(covered);
      first = covered && x < first ? x : first;
      last = covered ? x : last;
      e0 += s.A[0];
      e1 += s.A[1];
      e2 += s.A[2];
    }
    if (last >= 0) bounds.add_span(y, first, last);
  }
}

// The plain version: every pixel centre of the triangle's box tested against the three
// directed edges, with the top-left rule written out.
void fill_reference(const FixedPoint in[3], uint8_t* data, int width, int height,
                    bool cull_back_faces) {
  FixedPoint v[3] = {in[0], in[1], in[2]};
  const int64_t area2 = raster::edge_function(v[0], v[1], v[2].x, v[2].y);
  if (area2 == 0 || (cull_back_faces && area2 > 0)) return;
  if (area2 < 0) std::swap(v[1], v[2]);
  int64_t minx = v[0].x, maxx = v[0].x, miny = v[0].y, maxy = v[0].y;
  for (const FixedPoint& p : v) {
    minx = std::min(minx, p.x), maxx = std::max(maxx, p.x);
    miny = std::min(miny, p.y), maxy = std::max(maxy, p.y);
  }
  const int64_t x0 = std::max<int64_t>(0, raster::floor_div(minx, raster::kOne));
  const int64_t x1 = std::min<int64_t>(width - 1, raster::floor_div(maxx, raster::kOne) + 1);
  const int64_t y0 = std::max<int64_t>(0, raster::floor_div(miny, raster::kOne));
  const int64_t y1 = std::min<int64_t>(height - 1, raster::floor_div(maxy, raster::kOne) + 1);
  for (int64_t y = y0; y <= y1; ++y)
    for (int64_t x = x0; x <= x1; ++x) {
      const int64_t px = x * raster::kOne, py = y * raster::kOne;
      bool covered = true;
      for (int i = 0; i < 3 && covered; ++i) {
        const FixedPoint a = v[i], b = v[(i + 1) % 3];
        const int64_t e = raster::edge_function(a, b, px, py);
        covered = e > 0 || (e == 0 && raster::is_top_left(a, b));
      }
      if (covered) data[static_cast<size_t>(y) * width + x] = 1;
    }
}

}  // namespace

MaskRasterizer::MaskRasterizer(double z_near, RasterMethod method)
    : z_near_(z_near), method_(method) {
  if (!(z_near > 0) || !std::isfinite(z_near))
    throw std::invalid_argument("MaskRasterizer: z_near must be > 0, got " +
                                std::to_string(z_near));
}

void MaskRasterizer::transform(const pose::Mesh& mesh, const pose::Intrinsics& K,
                               const pose::Pose& pose) {
  if (!std::isfinite(K.fx) || !std::isfinite(K.fy) || !(K.fx > 0) || !(K.fy > 0) ||
      !std::isfinite(K.cx) || !std::isfinite(K.cy))
    throw std::invalid_argument("MaskRasterizer: bad intrinsics fx=" + std::to_string(K.fx) +
                                " fy=" + std::to_string(K.fy));
  cam_.resize(3, mesh.vertices.cols());
  cam_.noalias() = pose.R * mesh.vertices;
  cam_.colwise() += pose.t;
  if (!cam_.allFinite())
    throw std::invalid_argument("MaskRasterizer: mesh vertices or pose are not finite");
}

void MaskRasterizer::raster(const pose::Mesh& mesh, const pose::Intrinsics& K,
                            const PixelBox& window, Mask& out) {
  if (window.width() > raster::kMaxWindow || window.height() > raster::kMaxWindow)
    throw std::invalid_argument("MaskRasterizer: window " + std::to_string(window.width()) + " x " +
                                std::to_string(window.height()) + " exceeds 65536");
  out.reset(window);
  if (out.window.empty()) return;
  const int W = window.width(), H = window.height();
  const ClipPlanes planes(K, z_near_, window.x0 - raster::kGuardBand,
                          window.x1 + raster::kGuardBand, window.y0 - raster::kGuardBand,
                          window.y1 + raster::kGuardBand);
  const int64_t ox = int64_t{window.x0} * raster::kOne, oy = int64_t{window.y0} * raster::kOne;
  auto project = [&](const Eigen::Vector3d& p) { return project_fixed(K, p, ox, oy); };
  const Eigen::Index V = cam_.cols();
  fixed_.resize(static_cast<size_t>(V));
  inside_.resize(static_cast<size_t>(V));
  for (Eigen::Index i = 0; i < V; ++i) {
    const Eigen::Vector3d p = cam_.col(i);
    inside_[i] = planes.inside(p);
    if (inside_[i]) fixed_[i] = project(p);
  }

  uint8_t* data = out.data.data();
  Bounds bounds;
  const bool reference = method_ == RasterMethod::kReference;
  auto draw = [&](const FixedPoint v[3]) {
    if (reference) return fill_reference(v, data, W, H, cull_back_faces_);
    TriangleSetup s;
    if (!raster::setup_triangle(v, W, H, cull_back_faces_, s)) return;
    if (s.xmax - s.xmin + 1 > kSpanMinWidth)
      fill_spans(s, data, W, bounds);
    else
      fill_small(s, data, W, bounds);
  };

  const Eigen::Index T = mesh.triangles.cols();
  const int* tri = mesh.triangles.data();
  for (Eigen::Index t = 0; t < T; ++t) {
    const int i0 = tri[3 * t], i1 = tri[3 * t + 1], i2 = tri[3 * t + 2];
    if (static_cast<uint64_t>(i0) >= static_cast<uint64_t>(V) ||
        static_cast<uint64_t>(i1) >= static_cast<uint64_t>(V) ||
        static_cast<uint64_t>(i2) >= static_cast<uint64_t>(V))
      throw std::invalid_argument("MaskRasterizer: triangle " + std::to_string(t) +
                                  " has a vertex index outside [0, " + std::to_string(V) + ")");
    if (inside_[i0] & inside_[i1] & inside_[i2]) {
      const FixedPoint v[3] = {fixed_[i0], fixed_[i1], fixed_[i2]};
      draw(v);
      continue;
    }
    if (cam_(2, i0) < z_near_ && cam_(2, i1) < z_near_ && cam_(2, i2) < z_near_) continue;
    const ClipVertex in[3] = {{cam_.col(i0), Eigen::Vector3f::Zero()},
                              {cam_.col(i1), Eigen::Vector3f::Zero()},
                              {cam_.col(i2), Eigen::Vector3f::Zero()}};
    ClipVertex poly[kMaxClipVertices];
    const int n = clip_triangle(in, planes, poly);
    FixedPoint f[kMaxClipVertices];
    for (int j = 0; j < n; ++j) f[j] = project(poly[j].p);
    for (int j = 1; j + 1 < n; ++j) {
      const FixedPoint v[3] = {f[0], f[j], f[j + 1]};
      draw(v);
    }
  }

  if (reference) {
    out.bbox = tight_bbox(out);
  } else if (bounds.x1 >= 0) {
    out.bbox = {window.x0 + bounds.x0, window.y0 + bounds.y0, window.x0 + bounds.x1 + 1,
                window.y0 + bounds.y1 + 1};
  }
}

void MaskRasterizer::rasterize(const pose::Mesh& mesh, const pose::Intrinsics& K,
                               const pose::Pose& pose, const PixelBox& window, Mask& out) {
  transform(mesh, K, pose);
  raster(mesh, K, window, out);
}

void MaskRasterizer::rasterize_footprint(const pose::Mesh& mesh, const pose::Intrinsics& K,
                                         const pose::Pose& pose, const PixelBox& limit, Mask& out) {
  transform(mesh, K, pose);
  PixelBox window = limit;
  const Eigen::Index V = cam_.cols();
  if (V > 0 && (cam_.row(2).array() >= z_near_).all()) {
    double umin = INFINITY, umax = -INFINITY, vmin = INFINITY, vmax = -INFINITY;
    for (Eigen::Index i = 0; i < V; ++i) {
      const double u = K.fx * cam_(0, i) / cam_(2, i) + K.cx;
      const double v = K.fy * cam_(1, i) / cam_(2, i) + K.cy;
      umin = std::min(umin, u), umax = std::max(umax, u);
      vmin = std::min(vmin, v), vmax = std::max(vmax, v);
    }
    // Every covered pixel centre lies inside the hull of the projections; one pixel of
    // slack absorbs the snapping to 1/256 pixel.
    auto clampd = [](double x) { return static_cast<int>(std::clamp(x, -2e9, 2e9)); };
    const PixelBox hull{clampd(std::floor(umin)) - 1, clampd(std::floor(vmin)) - 1,
                        clampd(std::ceil(umax)) + 2, clampd(std::ceil(vmax)) + 2};
    window = intersect(hull, limit);
  } else if (V == 0) {
    window = PixelBox{};
  }
  raster(mesh, K, window, out);
}

}  // namespace cullnet::render
