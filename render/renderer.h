// Z-buffered shaded renderer of meshes over a background image, for synthetic training
// images: per-vertex colours (interpolated) or a flat colour, Lambertian + ambient light,
// several objects sharing one z-buffer. Besides the image it gives each object's full
// mask (every pixel it covers, equal to MaskRasterizer's) and visible mask (the pixels
// where it is the nearest surface).
//
// Coverage is exactly the mask rasteriser's (same clipping, snapping, top-left rule);
// depth and colour are interpolated perspective-correctly: with screen-space
// barycentrics l_i and camera depths z_i, 1/z = sum l_i / z_i and a = z sum l_i a_i / z_i.
// Shading is per face (flat): c = albedo (ambient + diffuse max(0, n . l)), n the face
// normal turned towards the camera (two-sided, for open meshes), l the unit direction
// towards the light in the camera frame.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/image.h"
#include "render/mask.h"
#include "render/raster_setup.h"

namespace cullnet::render {

struct Material {
  bool use_vertex_colors = false;                // the mesh's colours (required then)
  Eigen::Vector3f flat_color{0.7f, 0.7f, 0.7f};  // RGB in [0, 1] otherwise
};

struct Light {
  Eigen::Vector3d direction{0, 0, -1};  // camera frame, towards the light (any length > 0)
  float ambient = 0.3f, diffuse = 0.7f;
};

struct RenderObject {
  const pose::Mesh* mesh = nullptr;
  pose::Pose pose;
  Material material;
};

struct RenderResult {
  Image rgb;                        // (H, W, 3): the objects over the background
  std::vector<float> depth;         // (H, W) camera z of the nearest surface; +inf: none
  std::vector<int> object_id;       // (H, W) index of the nearest object; -1: background
  std::vector<Mask> full_masks;     // per object, over the whole image
  std::vector<Mask> visible_masks;  // per object, over the whole image
};

class Renderer {
 public:
  explicit Renderer(double z_near = 0.01);

  // Renders `objects` at their poses over `background` (RGB; its size is the image's).
  // out's buffers are reused between calls. Throws std::invalid_argument for a missing
  // mesh, bad indices, missing vertex colours, a zero light direction or a bad image.
  void render(const Image& background, const pose::Intrinsics& K,
              const std::vector<RenderObject>& objects, const Light& light, RenderResult& out);

 private:
  void draw_object(int id, const RenderObject& obj, const pose::Intrinsics& K,
                   const Eigen::Vector3d& light_dir, const Light& light, RenderResult& out);

  double z_near_;
  Eigen::Matrix3Xd cam_;  // (3, V) camera-frame vertices of the current object
};

}  // namespace cullnet::render
