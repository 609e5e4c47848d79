// Scanline rasteriser of a mesh's silhouette under a pose into a binary mask -- the mask
// CullNet's 4th input channel is made of (paper Sec. 3.2).
//
// A pixel is set when its centre (integer coordinates, pose/camera.h) lies inside a
// projected triangle; the top-left rule on exact fixed-point edge functions
// (raster_setup.h) gives no gaps and no double coverage, so the silhouette of a closed
// mesh does not depend on its triangulation. Triangles crossing z = z_near are clipped;
// nothing behind the camera is drawn. Only the window's pixels are rendered.
//
// Three methods, switchable at run time, all giving identical masks (tests compare them):
//   kBatched (default)  the mesh prepared once (render/prepared_mesh.h; the pose::Mesh
//                       overloads keep a prepared copy of the last mesh, compared bitwise
//                       on every call and prepared anew when it differs -- pass a
//                       PreparedMesh to skip the comparison),
//                       vertices transformed and projected in one vectorised loop, a
//                       vectorised pass that drops the triangles whose box holds no pixel
//                       centre and decides the coverage of those whose box holds at most
//                       2 x 2 (most of a fine mesh's), and back faces skipped when that
//                       provably changes nothing (set_auto_cull);
//   kScanline           the same per-triangle fill over the mesh as given, one triangle
//                       at a time: per-row spans of large triangles, an edge-function
//                       loop for small ones;
//   kReference          the plain version: every pixel centre of each triangle's box
//                       tested against its three edges.
// An object keeps its buffers between calls: no allocation once they have grown.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <vector>

#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/mask.h"
#include "render/prepared_mesh.h"
#include "render/raster_setup.h"

namespace cullnet::render {

enum class RasterMethod { kBatched, kScanline, kReference };

class MaskRasterizer {
 public:
  explicit MaskRasterizer(double z_near = 0.01, RasterMethod method = RasterMethod::kBatched);

  void set_method(RasterMethod m) { method_ = m; }
  RasterMethod method() const { return method_; }
  double z_near() const { return z_near_; }
  // Always skip triangles facing away from the camera (off by default), whatever the
  // mesh: right only for closed meshes seen from outside and not cut by the near plane.
  void set_cull_back_faces(bool on) { cull_back_faces_ = on; }
  bool cull_back_faces() const { return cull_back_faces_; }
  // kBatched: skip back faces exactly when that cannot change the mask -- the mesh is
  // closed (PreparedMesh::closed) and no vertex needs clipping (proof in the .cpp).
  // On by default; off draws every triangle.
  void set_auto_cull(bool on) { auto_cull_ = on; }
  bool auto_cull() const { return auto_cull_; }
  // Whether the last call skipped back faces (forced or automatic).
  bool last_culled() const { return last_culled_; }

  // Renders into out over `window` (image coordinates; at most 65536 pixels a side) and
  // sets out.bbox. Throws std::invalid_argument for bad triangle indices, non-finite
  // vertices or pose, or focal lengths that are not positive and finite.
  void rasterize(const pose::Mesh& mesh, const pose::Intrinsics& K, const pose::Pose& pose,
                 const PixelBox& window, Mask& out);
  void rasterize(const PreparedMesh& mesh, const pose::Intrinsics& K, const pose::Pose& pose,
                 const PixelBox& window, Mask& out);

  // As rasterize, over the bounding box of the projected vertices clipped to `limit`
  // (all of `limit` when some vertex lies in front of the near plane): the smallest
  // window that holds the whole mask inside `limit`.
  void rasterize_footprint(const pose::Mesh& mesh, const pose::Intrinsics& K,
                           const pose::Pose& pose, const PixelBox& limit, Mask& out);
  void rasterize_footprint(const PreparedMesh& mesh, const pose::Intrinsics& K,
                           const pose::Pose& pose, const PixelBox& limit, Mask& out);

 private:
  // Over `box`, or with footprint over the footprint's window inside it. One of mesh
  // and prepared is given.
  void run(const pose::Mesh* mesh, const PreparedMesh* prepared, const pose::Intrinsics& K,
           const pose::Pose& pose, const PixelBox& box, bool footprint, Mask& out);
  const PreparedMesh& prepared_for(const pose::Mesh& mesh);
  // kScanline, kReference: the mesh as given.
  void transform(const Eigen::Matrix3Xd& vertices, const pose::Pose& pose);
  PixelBox footprint_window(const pose::Intrinsics& K, const PixelBox& limit) const;
  void raster(const Eigen::Matrix3Xi& triangles, const pose::Intrinsics& K, const PixelBox& window,
              bool reference, Mask& out);
  // kBatched.
  void project_batched(const PreparedMesh& mesh, const pose::Intrinsics& K, const pose::Pose& pose);
  PixelBox footprint_window_batched(const PixelBox& limit) const;
  void raster_batched(const PreparedMesh& mesh, const pose::Intrinsics& K, const pose::Pose& pose,
                      const PixelBox& window, Mask& out);

  double z_near_;
  RasterMethod method_;
  bool cull_back_faces_ = false;
  bool auto_cull_ = true;
  bool last_culled_ = false;
  Eigen::Matrix3Xd cam_;                   // (3, V) camera-frame vertices
  std::vector<raster::FixedPoint> fixed_;  // (V) window-relative fixed-point projections
  std::vector<uint8_t> inside_;            // (V) vertex inside all clip planes
  // kBatched, over the prepared vertices:
  std::vector<double> u_, v_;                 // (V') pixel coordinates
  std::vector<uint8_t> front_;                // (V') z >= z_near
  int64_t behind_ = 0;                        // vertices with z < z_near
  std::vector<int32_t> fx_, fy_;              // (V') window-relative fixed point
  std::vector<int32_t> cover_;                // (T') what to draw of each triangle
  std::vector<int32_t> origin_x_, origin_y_;  // (T') first pixel centre of its box
  std::optional<PreparedMesh> cache_;         // the pose::Mesh overloads' prepared copy
};

}  // namespace cullnet::render
