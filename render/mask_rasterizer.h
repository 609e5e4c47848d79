// Scanline rasteriser of a mesh's silhouette under a pose into a binary mask -- the mask
// CullNet's 4th input channel is made of (paper Sec. 3.2).
//
// A pixel is set when its centre (integer coordinates, pose/camera.h) lies inside a
// projected triangle; the top-left rule on exact fixed-point edge functions
// (raster_setup.h) gives no gaps and no double coverage, so the silhouette of a closed
// mesh does not depend on its triangulation. Triangles crossing z = z_near are clipped;
// nothing behind the camera is drawn. Only the window's pixels are rendered.
//
// Two methods, switchable at run time: kScanline (per-row spans of large triangles, a
// small edge-function loop for tiny ones) and kReference (per-pixel point-in-triangle
// test over each triangle's bounding box). Both give identical masks; tests compare them.
// An object keeps its buffers between calls: no allocation once they have grown.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/mask.h"
#include "render/raster_setup.h"

namespace cullnet::render {

enum class RasterMethod { kScanline, kReference };

class MaskRasterizer {
 public:
  explicit MaskRasterizer(double z_near = 0.01, RasterMethod method = RasterMethod::kScanline);

  void set_method(RasterMethod m) { method_ = m; }
  RasterMethod method() const { return method_; }
  double z_near() const { return z_near_; }
  // Skip triangles facing away from the camera (off by default). Only for closed meshes
  // seen from outside and not cut by the near plane: then the silhouette is the union of
  // the front faces and half the triangles need no work.
  void set_cull_back_faces(bool on) { cull_back_faces_ = on; }
  bool cull_back_faces() const { return cull_back_faces_; }

  // Renders into out over `window` (image coordinates; at most 65536 pixels a side) and
  // sets out.bbox. Throws std::invalid_argument for bad triangle indices, non-finite
  // vertices or pose, or focal lengths that are not positive and finite.
  void rasterize(const pose::Mesh& mesh, const pose::Intrinsics& K, const pose::Pose& pose,
                 const PixelBox& window, Mask& out);

  // As rasterize, over the bounding box of the projected vertices clipped to `limit`
  // (all of `limit` when some vertex lies in front of the near plane): the smallest
  // window that holds the whole mask inside `limit`.
  void rasterize_footprint(const pose::Mesh& mesh, const pose::Intrinsics& K,
                           const pose::Pose& pose, const PixelBox& limit, Mask& out);

 private:
  void transform(const pose::Mesh& mesh, const pose::Intrinsics& K, const pose::Pose& pose);
  void raster(const pose::Mesh& mesh, const pose::Intrinsics& K, const PixelBox& window, Mask& out);

  double z_near_;
  RasterMethod method_;
  bool cull_back_faces_ = false;
  Eigen::Matrix3Xd cam_;                   // (3, V) camera-frame vertices
  std::vector<raster::FixedPoint> fixed_;  // (V) window-relative fixed-point projections
  std::vector<uint8_t> inside_;            // (V) vertex inside all clip planes
};

}  // namespace cullnet::render
