// Clipping of one camera-frame triangle against the near plane z = z_near and a guard
// band around the raster window (far enough out that it never changes a covered pixel:
// it only keeps the fixed-point coordinates of raster_setup.h in range). Shared by the
// mask rasteriser and the shaded renderer, so both see identical clipped geometry.
#pragma once

#include <Eigen/Core>
#include <cmath>

#include "pose/camera.h"
#include "render/raster_setup.h"

namespace cullnet::render {

struct ClipVertex {
  Eigen::Vector3d p;      // camera frame, metres
  Eigen::Vector3f color;  // attribute interpolated linearly in 3D (renderer only)
};

// Five planes a(P) = n . P + d >= 0 in the camera frame: z >= z_near and
// umin <= u <= umax, vmin <= v <= vmax for the projection u = fx x / z + cx (written as
// fx x + (cx - umin) z >= 0 etc., valid where z > 0).
struct ClipPlanes {
  Eigen::Vector4d plane[5];

  ClipPlanes(const pose::Intrinsics& K, double z_near, double umin, double umax, double vmin,
             double vmax);
  double distance(int i, const Eigen::Vector3d& p) const {
    return plane[i].head<3>().dot(p) + plane[i][3];
  }
  bool inside(const Eigen::Vector3d& p) const {
    for (int i = 0; i < 5; ++i)
      if (distance(i, p) < 0) return false;
    return true;
  }
};

constexpr int kMaxClipVertices = 3 + 5;

// Sutherland-Hodgman clip of the triangle (in[0], in[1], in[2]) into the convex polygon
// out[0..n), returning n (0 when nothing is left). A crossing point is always computed
// from the inside end towards the outside end, so an edge shared by two triangles is
// cut at bit-identical points in both.
int clip_triangle(const ClipVertex in[3], const ClipPlanes& planes,
                  ClipVertex out[kMaxClipVertices]);

// One coordinate of the camera-frame point R X + t of model point X (pose/camera.h),
// r = row k of R: fma(r2, Z, fma(r1, Y, r0 X)) + t_k, written with explicit fused
// multiply-adds so that the compiler cannot contract it differently in scalar and
// vectorised loops: every rasteriser path snaps a vertex to the same fixed-point position.
inline double camera_coordinate(double r0, double r1, double r2, double t, double X, double Y,
                                double Z) {
  return std::fma(r2, Z, std::fma(r1, Y, r0 * X)) + t;
}
inline Eigen::Vector3d to_camera(const pose::Pose& pose, double X, double Y, double Z) {
  Eigen::Vector3d p;
  for (int k = 0; k < 3; ++k)
    p[k] = camera_coordinate(pose.R(k, 0), pose.R(k, 1), pose.R(k, 2), pose.t[k], X, Y, Z);
  return p;
}

// The fixed-point pixel position of camera-frame point p (z > 0) relative to the window
// origin (ox, oy), given in fixed point. Snapped in image coordinates and shifted by whole
// pixels, so that a pixel's coverage does not depend on the window it is rendered in.
inline raster::FixedPoint project_fixed(const pose::Intrinsics& K, const Eigen::Vector3d& p,
                                        int64_t ox, int64_t oy) {
  return {raster::to_fixed(K.fx * p.x() / p.z() + K.cx) - ox,
          raster::to_fixed(K.fy * p.y() / p.z() + K.cy) - oy};
}

}  // namespace cullnet::render
