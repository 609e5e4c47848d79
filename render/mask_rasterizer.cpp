#include "render/mask_rasterizer.h"

#include <algorithm>
#include <cfloat>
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

void check_intrinsics(const pose::Intrinsics& K) {
  if (!std::isfinite(K.fx) || !std::isfinite(K.fy) || !(K.fx > 0) || !(K.fy > 0) ||
      !std::isfinite(K.cx) || !std::isfinite(K.cy))
    throw std::invalid_argument("MaskRasterizer: bad intrinsics fx=" + std::to_string(K.fx) +
                                " fy=" + std::to_string(K.fy));
}

void check_window(const PixelBox& window) {
  if (window.width() > raster::kMaxWindow || window.height() > raster::kMaxWindow)
    throw std::invalid_argument("MaskRasterizer: window " + std::to_string(window.width()) + " x " +
                                std::to_string(window.height()) + " exceeds 65536");
}

ClipPlanes clip_planes(const pose::Intrinsics& K, double z_near, const PixelBox& window) {
  return ClipPlanes(K, z_near, window.x0 - raster::kGuardBand, window.x1 + raster::kGuardBand,
                    window.y0 - raster::kGuardBand, window.y1 + raster::kGuardBand);
}

PixelBox image_box(const Bounds& bounds, const PixelBox& window) {
  if (bounds.x1 < 0) return PixelBox{};
  return {window.x0 + bounds.x0, window.y0 + bounds.y0, window.x0 + bounds.x1 + 1,
          window.y0 + bounds.y1 + 1};
}

// The footprint window: every covered pixel centre lies inside the hull of the
// projections, [umin, umax] x [vmin, vmax]; one pixel of slack absorbs the snapping to
// 1/256 pixel.
PixelBox hull_window(double umin, double umax, double vmin, double vmax, const PixelBox& limit) {
  auto clampd = [](double x) { return static_cast<int>(std::clamp(x, -2e9, 2e9)); };
  const PixelBox hull{clampd(std::floor(umin)) - 1, clampd(std::floor(vmin)) - 1,
                      clampd(std::ceil(umax)) + 2, clampd(std::ceil(vmax)) + 2};
  return intersect(hull, limit);
}

// The scanline fills of one screen triangle.
inline void draw_scanline(const FixedPoint v[3], int W, int H, bool cull, uint8_t* data,
                          Bounds& bounds) {
  TriangleSetup s;
  if (!raster::setup_triangle(v, W, H, cull, s)) return;
  if (s.xmax - s.xmin + 1 > kSpanMinWidth)
    fill_spans(s, data, W, bounds);
  else
    fill_small(s, data, W, bounds);
}

// Which of the pixel centres (0, 0), (1, 0), (0, 1), (1, 1) (bits 0..3, in pixels) lie on
// the inner side of the edge (x0, y0) -> (x1, y1) (fixed point, relative), with the
// top-left rule; negative = 1: the triangle has negative area, and setup_triangle
// reverses its edges. Flags are int32 0/1, not bool, so that the caller's loop
// vectorises with one lane type.
inline int32_t edge_covers(int32_t x0, int32_t y0, int32_t x1, int32_t y1, int32_t negative) {
  constexpr int32_t kOne = static_cast<int32_t>(raster::kOne);
  const int32_t dx = x1 - x0, dy = y1 - y0;
  // E(p) = dx (p.y - y0) - dy (p.x - x0)
  const int32_t e00 = dy * x0 - dx * y0;
  const int32_t e10 = e00 - dy * kOne, e01 = e00 + dx * kOne, e11 = e01 - dy * kOne;
  // raster::is_top_left; a reversed edge is top-left exactly when the edge is not.
  const int32_t top_left = (dy < 0) | ((dy == 0) & (dx > 0));
  const int32_t bias = top_left ^ negative ^ 1;  // 0 for a top-left edge after orienting
  const int32_t s = 1 - 2 * negative;
  return (s * e00 >= bias) | (s * e10 >= bias) << 1 | (s * e01 >= bias) << 2 |
         (s * e11 >= bias) << 3;
}

// kBatched's classification pass over the (3, T) triangles and the (V) window-relative
// fixed-point vertices X, Y, written to vectorise (int32 lanes throughout). cover[t] is
//   0              nothing to draw: no pixel centre of the W x H window in t's box, or a
//                  small triangle (below) of zero area or (kCull) facing away (area2 > 0,
//                  raster_setup.h);
//   kNeedsSetup    t's box spans more than 2 x 2 pixel centres, or touches the window's
//                  last row or column: setup_triangle and fills (which test area and
//                  facing themselves);
//   bits 0..3      a small triangle: which of the pixels (x0, y0), (x0 + 1, y0),
//                  (x0, y0 + 1), (x0 + 1, y0 + 1) it covers, (x0, y0) = origin[t], all
//                  four inside the window; the edge functions and top-left rule of
//                  setup_triangle in int32 relative to (x0, y0) (|coordinates| < 3
//                  pixels, so every product is below 2^21).
// origin is (0, 0) for the first two.
constexpr int32_t kNeedsSetup = 0x10;

template <bool kCull>
void classify_triangles(const int* __restrict tri, Eigen::Index T, const int32_t* __restrict X,
                        const int32_t* __restrict Y, int W, int H, int32_t* __restrict cover,
                        int32_t* __restrict origin_x, int32_t* __restrict origin_y) {
  constexpr int32_t kOne = static_cast<int32_t>(raster::kOne);
  constexpr int kBits = raster::kSubpixelBits;
  for (Eigen::Index t = 0; t < T; ++t) {
    const int a = tri[3 * t], b = tri[3 * t + 1], c = tri[3 * t + 2];
    const int32_t ax = X[a], ay = Y[a], bx = X[b], by = Y[b], cx = X[c], cy = Y[c];
    // Pixel centres in the box (raster::ceil_pixel, floor_pixel), before clamping to
    // the window.
    const int32_t px0 = (std::min(ax, std::min(bx, cx)) + kOne - 1) >> kBits;
    const int32_t px1 = std::max(ax, std::max(bx, cx)) >> kBits;
    const int32_t py0 = (std::min(ay, std::min(by, cy)) + kOne - 1) >> kBits;
    const int32_t py1 = std::max(ay, std::max(by, cy)) >> kBits;
    const int32_t in_window =
        (std::max(0, px0) <= std::min(W - 1, px1)) & (std::max(0, py0) <= std::min(H - 1, py1));
    const int32_t small = (px1 - px0 <= 1) & (py1 - py0 <= 1) & (px0 >= 0) & (py0 >= 0) &
                          (px0 + 1 <= W - 1) & (py0 + 1 <= H - 1);
    // Coordinates relative to the first pixel centre; 0 for the others (no overflow in
    // lanes whose result is not used).
    const int32_t m = -small, ox = px0 * kOne, oy = py0 * kOne;
    const int32_t rax = (ax - ox) & m, rbx = (bx - ox) & m, rcx = (cx - ox) & m;
    const int32_t ray = (ay - oy) & m, rby = (by - oy) & m, rcy = (cy - oy) & m;
    // edge_function(v[1], v[2], v[0]) of setup_triangle
    const int32_t area2 = (rcx - rbx) * (ray - rby) - (rcy - rby) * (rax - rbx);
    const int32_t keep = in_window & ((small ^ 1) | (kCull ? area2 < 0 : area2 != 0));
    const int32_t negative = area2 < 0;
    const int32_t covered = edge_covers(rax, ray, rbx, rby, negative) &
                            edge_covers(rbx, rby, rcx, rcy, negative) &
                            edge_covers(rcx, rcy, rax, ray, negative);
    const int32_t col1 = px0 + 1 <= px1, row1 = py0 + 1 <= py1;
    const int32_t bits = covered & (1 | col1 << 1 | row1 << 2 | (col1 & row1) << 3) & -keep;
    cover[t] = small ? bits : keep * kNeedsSetup;
    const int32_t drawn = small & (bits != 0);
    origin_x[t] = drawn ? px0 : 0;
    origin_y[t] = drawn ? py0 : 0;
  }
}

// Grows bounds to hold the pixels of classify_triangles' small triangles (vectorises).
void add_small_triangles(const int32_t* __restrict cover, const int32_t* __restrict origin_x,
                         const int32_t* __restrict origin_y, Eigen::Index T, Bounds& bounds) {
  int32_t x0 = bounds.x0, x1 = bounds.x1, y0 = bounds.y0, y1 = bounds.y1;
  for (Eigen::Index t = 0; t < T; ++t) {
    const int32_t c = cover[t];
    const int32_t drawn = -((c != 0) & ((c & kNeedsSetup) == 0));  // all ones or 0
    // Column x0 holds bits 0 and 2, row y0 bits 0 and 1; not drawn: an empty box.
    auto pick = [drawn](int32_t v, int32_t otherwise) {
      return (v & drawn) | (otherwise & ~drawn);
    };
    const int32_t lo_x = pick(origin_x[t] + ((c & 5) == 0), INT32_MAX);
    const int32_t hi_x = pick(origin_x[t] + ((c & 10) != 0), -1);
    const int32_t lo_y = pick(origin_y[t] + ((c & 3) == 0), INT32_MAX);
    const int32_t hi_y = pick(origin_y[t] + ((c & 12) != 0), -1);
    x0 = std::min(x0, lo_x);
    x1 = std::max(x1, hi_x);
    y0 = std::min(y0, lo_y);
    y1 = std::max(y1, hi_y);
  }
  bounds.x0 = x0, bounds.x1 = x1, bounds.y0 = y0, bounds.y1 = y1;
}

}  // namespace

MaskRasterizer::MaskRasterizer(double z_near, RasterMethod method)
    : z_near_(z_near), method_(method) {
  if (!(z_near > 0) || !std::isfinite(z_near))
    throw std::invalid_argument("MaskRasterizer: z_near must be > 0, got " +
                                std::to_string(z_near));
}

void MaskRasterizer::rasterize(const pose::Mesh& mesh, const pose::Intrinsics& K,
                               const pose::Pose& pose, const PixelBox& window, Mask& out) {
  run(&mesh, nullptr, K, pose, window, false, out);
}

void MaskRasterizer::rasterize(const PreparedMesh& mesh, const pose::Intrinsics& K,
                               const pose::Pose& pose, const PixelBox& window, Mask& out) {
  run(nullptr, &mesh, K, pose, window, false, out);
}

void MaskRasterizer::rasterize_footprint(const pose::Mesh& mesh, const pose::Intrinsics& K,
                                         const pose::Pose& pose, const PixelBox& limit, Mask& out) {
  run(&mesh, nullptr, K, pose, limit, true, out);
}

void MaskRasterizer::rasterize_footprint(const PreparedMesh& mesh, const pose::Intrinsics& K,
                                         const pose::Pose& pose, const PixelBox& limit, Mask& out) {
  run(nullptr, &mesh, K, pose, limit, true, out);
}

void MaskRasterizer::run(const pose::Mesh* mesh, const PreparedMesh* prepared,
                         const pose::Intrinsics& K, const pose::Pose& pose, const PixelBox& box,
                         bool footprint, Mask& out) {
  check_intrinsics(K);
  last_culled_ = false;
  if (method_ == RasterMethod::kBatched) {
    const PreparedMesh& pm = prepared ? *prepared : prepared_for(*mesh);
    project_batched(pm, K, pose);
    raster_batched(pm, K, pose, footprint ? footprint_window_batched(box) : box, out);
  } else {
    const pose::Mesh& m = prepared ? prepared->source() : *mesh;
    transform(m.vertices, pose);
    raster(m.triangles, K, footprint ? footprint_window(K, box) : box,
           method_ == RasterMethod::kReference, out);
  }
}

const PreparedMesh& MaskRasterizer::prepared_for(const pose::Mesh& mesh) {
  if (!cache_ || !cache_->prepared_from(mesh)) {
    cache_.reset();
    cache_.emplace(mesh);
  }
  return *cache_;
}

void MaskRasterizer::transform(const Eigen::Matrix3Xd& vertices, const pose::Pose& pose) {
  const Eigen::Index V = vertices.cols();
  cam_.resize(3, V);
  for (Eigen::Index i = 0; i < V; ++i)
    cam_.col(i) = to_camera(pose, vertices(0, i), vertices(1, i), vertices(2, i));
  if (!cam_.allFinite())
    throw std::invalid_argument("MaskRasterizer: mesh vertices or pose are not finite");
}

PixelBox MaskRasterizer::footprint_window(const pose::Intrinsics& K, const PixelBox& limit) const {
  const Eigen::Index V = cam_.cols();
  if (V == 0) return PixelBox{};
  if (!(cam_.row(2).array() >= z_near_).all()) return limit;
  double umin = INFINITY, umax = -INFINITY, vmin = INFINITY, vmax = -INFINITY;
  for (Eigen::Index i = 0; i < V; ++i) {
    const double u = K.fx * cam_(0, i) / cam_(2, i) + K.cx;
    const double v = K.fy * cam_(1, i) / cam_(2, i) + K.cy;
    umin = std::min(umin, u), umax = std::max(umax, u);
    vmin = std::min(vmin, v), vmax = std::max(vmax, v);
  }
  return hull_window(umin, umax, vmin, vmax, limit);
}

void MaskRasterizer::raster(const Eigen::Matrix3Xi& triangles, const pose::Intrinsics& K,
                            const PixelBox& window, bool reference, Mask& out) {
  check_window(window);
  out.reset(window);
  last_culled_ = cull_back_faces_;
  if (out.window.empty()) return;
  const int W = window.width(), H = window.height();
  const ClipPlanes planes = clip_planes(K, z_near_, window);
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
  const bool cull = cull_back_faces_;
  auto draw = [&](const FixedPoint v[3]) {
    if (reference) return fill_reference(v, data, W, H, cull);
    draw_scanline(v, W, H, cull, data, bounds);
  };

  const Eigen::Index T = triangles.cols();
  const int* tri = triangles.data();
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
  out.bbox = reference ? tight_bbox(out) : image_box(bounds, window);
}

void MaskRasterizer::project_batched(const PreparedMesh& mesh, const pose::Intrinsics& K,
                                     const pose::Pose& pose) {
  const Eigen::Index V = mesh.vertices().cols();
  u_.resize(static_cast<size_t>(V));
  v_.resize(static_cast<size_t>(V));
  front_.resize(static_cast<size_t>(V));
  // Locals, so that the compiler sees no aliasing with the outputs and vectorises.
  const double r00 = pose.R(0, 0), r01 = pose.R(0, 1), r02 = pose.R(0, 2), t0 = pose.t[0];
  const double r10 = pose.R(1, 0), r11 = pose.R(1, 1), r12 = pose.R(1, 2), t1 = pose.t[1];
  const double r20 = pose.R(2, 0), r21 = pose.R(2, 1), r22 = pose.R(2, 2), t2 = pose.t[2];
  const double fx = K.fx, fy = K.fy, cx = K.cx, cy = K.cy, z_near = z_near_;
  const double* __restrict P = mesh.vertices().data();  // (3, V)
  double* __restrict u = u_.data();
  double* __restrict v = v_.data();
  uint8_t* __restrict front = front_.data();
  int bad = 0;
  int64_t behind = 0;
  for (Eigen::Index i = 0; i < V; ++i) {
    const double X = P[3 * i], Y = P[3 * i + 1], Z = P[3 * i + 2];
    const double x = camera_coordinate(r00, r01, r02, t0, X, Y, Z);
    const double y = camera_coordinate(r10, r11, r12, t1, X, Y, Z);
    const double z = camera_coordinate(r20, r21, r22, t2, X, Y, Z);
    const bool in_front = z >= z_near;
    // As project_fixed; 0 (unused) behind the near plane, where z may be 0.
    u[i] = in_front ? fx * x / z + cx : 0.0;
    v[i] = in_front ? fy * y / z + cy : 0.0;
    front[i] = in_front;
    behind += !in_front;
    bad |= !(std::abs(x) <= DBL_MAX) | !(std::abs(y) <= DBL_MAX) | !(std::abs(z) <= DBL_MAX);
  }
  behind_ = behind;
  if (bad) throw std::invalid_argument("MaskRasterizer: mesh vertices or pose are not finite");
}

PixelBox MaskRasterizer::footprint_window_batched(const PixelBox& limit) const {
  const size_t V = u_.size();
  if (V == 0) return PixelBox{};
  if (behind_ > 0) return limit;
  double umin = INFINITY, umax = -INFINITY, vmin = INFINITY, vmax = -INFINITY;
  for (size_t i = 0; i < V; ++i) {
    umin = std::min(umin, u_[i]), umax = std::max(umax, u_[i]);
    vmin = std::min(vmin, v_[i]), vmax = std::max(vmax, v_[i]);
  }
  return hull_window(umin, umax, vmin, vmax, limit);
}

void MaskRasterizer::raster_batched(const PreparedMesh& mesh, const pose::Intrinsics& K,
                                    const pose::Pose& pose, const PixelBox& window, Mask& out) {
  check_window(window);
  out.reset(window);
  if (out.window.empty()) return;
  const int W = window.width(), H = window.height();
  const size_t V = u_.size();
  fx_.resize(V);
  fy_.resize(V);
  inside_.resize(V);

  // Window-relative fixed point (project_fixed: snapped in image coordinates, then
  // shifted; exact in double below 2^53). A vertex well inside the guard band
  // (half of it) is inside every clip plane whatever the rounding of ClipPlanes; the
  // others get ClipPlanes' own test.
  const double ox = double(window.x0) * double(raster::kOne);
  const double oy = double(window.y0) * double(raster::kOne);
  const double gx0 = window.x0 - raster::kGuardBand / 2, gx1 = window.x1 + raster::kGuardBand / 2;
  const double gy0 = window.y0 - raster::kGuardBand / 2, gy1 = window.y1 + raster::kGuardBand / 2;
  {
    const double* __restrict u = u_.data();
    const double* __restrict v = v_.data();
    const uint8_t* __restrict front = front_.data();
    int32_t* __restrict X = fx_.data();
    int32_t* __restrict Y = fy_.data();
    uint8_t* __restrict inside = inside_.data();
    int64_t unsure = 0;
    for (size_t i = 0; i < V; ++i) {
      const bool safe = front[i] & (u[i] >= gx0) & (u[i] <= gx1) & (v[i] >= gy0) & (v[i] <= gy1);
      X[i] = static_cast<int32_t>(safe ? std::nearbyint(u[i] * double(raster::kOne)) - ox : 0.0);
      Y[i] = static_cast<int32_t>(safe ? std::nearbyint(v[i] * double(raster::kOne)) - oy : 0.0);
      inside[i] = safe;
      unsure += !safe;
    }
    int64_t clipped = 0;
    if (unsure > 0) {
      const ClipPlanes planes = clip_planes(K, z_near_, window);
      const int64_t iox = int64_t{window.x0} * raster::kOne,
                    ioy = int64_t{window.y0} * raster::kOne;
      for (size_t i = 0; i < V; ++i) {
        if (inside[i]) continue;
        const Eigen::Vector3d p =
            to_camera(pose, mesh.vertices()(0, i), mesh.vertices()(1, i), mesh.vertices()(2, i));
        if (front[i] && planes.inside(p)) {
          const FixedPoint f = project_fixed(K, p, iox, ioy);
          X[i] = static_cast<int32_t>(f.x);
          Y[i] = static_cast<int32_t>(f.y);
          inside[i] = 1;
        } else {
          ++clipped;
        }
      }
    }
    if (clipped > 0) {
      // Some triangle needs clipping: the per-triangle path over the prepared mesh.
      transform(mesh.vertices(), pose);
      raster(mesh.triangles(), K, window, false, out);
      return;
    }
  }

  // Every vertex is inside the clip planes here: nothing is clipped. Why skipping back
  // faces then cannot change the mask of a closed mesh: Every drawn triangle is then the triangle
  // of its three snapped vertices, and a vertex (merged by position, prepared_mesh.h) has one
  // snapped position. Take a pixel centre q. The top-left rule decides coverage as the strict
  // interior test at q' = q + (e, e^2) for an infinitesimal e > 0: on an edge with E(q) = 0, E(q')
  // = -dy e + dx e^2 is positive exactly when dy < 0, or dy == 0 and dx > 0 (raster::is_top_left);
  // and q' lies on no line through two vertices. For a triangle t of orientation s_t =
  // sign(area2_t) != 0, s_t [q' inside t] is (up to one global sign) the winding number of t's
  // boundary loop around q'. Winding numbers add over loops, and in the sum over all triangles
  // every directed edge a -> b cancels against a b -> a (PreparedMesh::closed), so
  //   sum_t s_t [q' inside t] = 0:
  // q' lies inside as many front faces (s = -1) as back faces (s = +1); triangles of zero
  // area cover nothing. So q is covered by some triangle exactly when it is covered by some
  // front face. (Clipping would add unmatched edges along the clip planes; hence the
  // no-clipping condition, which also rules out a camera inside the object.)
  const bool cull = cull_back_faces_ || (auto_cull_ && mesh.closed());
  last_culled_ = cull;
  const Eigen::Index T = mesh.triangles().cols();
  cover_.resize(static_cast<size_t>(T));
  origin_x_.resize(static_cast<size_t>(T));
  origin_y_.resize(static_cast<size_t>(T));
  const int* tri = mesh.triangles().data();
  uint8_t* data = out.data.data();
  Bounds bounds;
  if (cull)
    classify_triangles<true>(tri, T, fx_.data(), fy_.data(), W, H, cover_.data(), origin_x_.data(),
                             origin_y_.data());
  else
    classify_triangles<false>(tri, T, fx_.data(), fy_.data(), W, H, cover_.data(), origin_x_.data(),
                              origin_y_.data());
  add_small_triangles(cover_.data(), origin_x_.data(), origin_y_.data(), T, bounds);
  // Small triangles: four unconditional ORs at their origin (all inside the window;
  // (0, 0) with no bits for those with nothing to draw, so no branch on what is
  // covered). The window holds (0, 0) .. (1, 1) whenever some triangle is small.
  const bool any_small = W >= 2 && H >= 2;
  for (Eigen::Index t = 0; t < T; ++t) {
    const int32_t c = cover_[t];
    if (c & kNeedsSetup) {
      const int a = tri[3 * t], b = tri[3 * t + 1], d = tri[3 * t + 2];
      const FixedPoint v[3] = {{fx_[a], fy_[a]}, {fx_[b], fy_[b]}, {fx_[d], fy_[d]}};
      draw_scanline(v, W, H, cull, data, bounds);
      continue;
    }
    if (!any_small) continue;
    uint8_t* p = data + static_cast<size_t>(origin_y_[t]) * W + origin_x_[t];
    p[0] |= static_cast<uint8_t>(c & 1);
    p[1] |= static_cast<uint8_t>(c >> 1 & 1);
    p[W] |= static_cast<uint8_t>(c >> 2 & 1);
    p[W + 1] |= static_cast<uint8_t>(c >> 3);
  }
  out.bbox = image_box(bounds, window);
}

}  // namespace cullnet::render
