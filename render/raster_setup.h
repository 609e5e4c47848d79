// Triangle setup shared by the mask rasteriser and the shaded renderer: vertices are
// snapped to a fixed-point grid of 1/256 pixel and coverage is decided by exact integer
// edge functions (Pineda 1988) with the top-left fill rule, so a pixel centre on an edge
// shared by two triangles belongs to exactly one of them whatever the triangulation.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace cullnet::render::raster {

constexpr int kSubpixelBits = 8;
constexpr int64_t kOne = int64_t{1} << kSubpixelBits;  // one pixel in fixed point
// Geometry is clipped this many pixels beyond the window (clip.h), and windows are at
// most kMaxWindow wide: fixed coordinates stay below 2^29 and every edge-function
// product below 2^60.
constexpr double kGuardBand = double(1 << 20);
constexpr int kMaxWindow = 1 << 16;

inline int64_t to_fixed(double v) {
  return std::llrint(v * double(kOne));
}

// Whole pixels below / above a fixed-point value (arithmetic shift: GCC and Clang
// define >> on negative values as floor, C++20 requires it).
inline int64_t floor_pixel(int64_t v) {
  return v >> kSubpixelBits;
}
inline int64_t ceil_pixel(int64_t v) {
  return (v + kOne - 1) >> kSubpixelBits;
}

// floor(a / b) and ceil(a / b) for b > 0.
inline int64_t floor_div(int64_t a, int64_t b) {
  const int64_t q = a / b;
  return (a % b != 0 && a < 0) ? q - 1 : q;
}
inline int64_t ceil_div(int64_t a, int64_t b) {
  return -floor_div(-a, b);
}

struct FixedPoint {
  int64_t x = 0, y = 0;  // window-relative, in 1/kOne pixel
};

// E(p) = (b.x - a.x)(p.y - a.y) - (b.y - a.y)(p.x - a.x): positive on the interior side
// of the edge a -> b of a triangle with positive area (y down: clockwise on screen).
inline int64_t edge_function(FixedPoint a, FixedPoint b, int64_t px, int64_t py) {
  return (b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x);
}

// Top-left rule for that orientation: a pixel centre exactly on an edge is covered only
// when the edge is a top edge (horizontal, interior below: dy == 0, dx > 0) or a left
// edge (interior to its right: dy < 0). Of the two directed copies of a shared edge
// exactly one passes.
inline bool is_top_left(FixedPoint a, FixedPoint b) {
  const int64_t dx = b.x - a.x, dy = b.y - a.y;
  return dy < 0 || (dy == 0 && dx > 0);
}

// Edge i is opposite vertex i (from v[(i+1)%3] to v[(i+2)%3]); at integer pixel (x, y)
// of the window, E_i = A[i] x + B[i] y + C[i] - bias[i] is >= 0 for all i exactly when
// the pixel is covered. C already has the bias subtracted; add it back for barycentrics.
struct TriangleSetup {
  int64_t A[3], B[3], C[3], bias[3];
  int64_t area2;               // twice the area, fixed units squared, > 0
  int order[3];                // input vertex index of setup vertex i (one swap at most)
  int xmin, xmax, ymin, ymax;  // inclusive pixel bounds, clamped to the window
};

// A triangle counter-clockwise seen from outside (pose/mesh.h) has NEGATIVE
// edge-function area when it faces the camera (x right, y down, looking along +z).
inline bool is_back_facing(int64_t area2) {
  return area2 > 0;
}

// False for a degenerate triangle, one whose bounds miss the width x height window, or,
// with cull_back_faces, one that faces away from the camera.
inline bool setup_triangle(const FixedPoint in[3], int width, int height, bool cull_back_faces,
                           TriangleSetup& s) {
  // Bounds first: most triangles of a finely tessellated mesh contain no pixel centre
  // and leave here, before any orientation work.
  const int64_t minx = std::min({in[0].x, in[1].x, in[2].x}),
                maxx = std::max({in[0].x, in[1].x, in[2].x});
  const int64_t miny = std::min({in[0].y, in[1].y, in[2].y}),
                maxy = std::max({in[0].y, in[1].y, in[2].y});
  s.xmin = static_cast<int>(std::max<int64_t>(0, ceil_pixel(minx)));
  s.xmax = static_cast<int>(std::min<int64_t>(width - 1, floor_pixel(maxx)));
  s.ymin = static_cast<int>(std::max<int64_t>(0, ceil_pixel(miny)));
  s.ymax = static_cast<int>(std::min<int64_t>(height - 1, floor_pixel(maxy)));
  if (s.xmin > s.xmax || s.ymin > s.ymax) return false;
  const int64_t area2 = edge_function(in[1], in[2], in[0].x, in[0].y);
  if (area2 == 0 || (cull_back_faces && is_back_facing(area2))) return false;
  // Orient to positive area by exchanging vertices 1 and 2 (selects, not a branch).
  const bool flip = area2 < 0;
  const FixedPoint v[3] = {in[0], flip ? in[2] : in[1], flip ? in[1] : in[2]};
  s.order[0] = 0, s.order[1] = flip ? 2 : 1, s.order[2] = flip ? 1 : 2;
  s.area2 = flip ? -area2 : area2;
  for (int i = 0; i < 3; ++i) {
    const FixedPoint a = v[(i + 1) % 3], b = v[(i + 2) % 3];
    const int64_t dx = b.x - a.x, dy = b.y - a.y;
    s.bias[i] = is_top_left(a, b) ? 0 : 1;
    s.A[i] = -dy * kOne;
    s.B[i] = dx * kOne;
    s.C[i] = dy * a.x - dx * a.y - s.bias[i];
  }
  return true;
}

}  // namespace cullnet::render::raster
