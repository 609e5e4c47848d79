// Z-buffered shaded renderer of meshes over a background image, for synthetic training
// images: per-vertex colours (interpolated) or a flat colour, Lambertian + ambient light,
// several objects sharing one z-buffer. Besides the image it gives each object's full
// mask (every pixel it covers, equal to MaskRasterizer's) and visible mask (the pixels
// where it is the nearest surface).
//
// Coverage is exactly the mask rasteriser's (same clipping, snapping, top-left rule);
// depth and colour are interpolated perspective-correctly: with screen-space
// barycentrics l_i and camera depths z_i, 1/z = sum l_i / z_i and a = z sum l_i a_i / z_i.
// Shading uses the face normal n (flat), turned towards the camera (two-sided, for open
// meshes), l the unit direction towards the light in the camera frame and v the unit
// direction from the pixel's surface point to the camera (per pixel):
//   c = colour * (albedo (ambient + diffuse max(0, n . l)) + specular max(0, n . h)^shininess)
// with h = (l + v) / |l + v| (Blinn-Phong; the highlight only where n . l > 0) and colour the
// light's RGB (white, or a warm/cool colour temperature). Real objects are glossy and lit by
// tinted light; a Lambertian-only render is one of the cues that separate renders from
// photographs.
//
// apply_sensor_effects() then turns the composite into what a camera records: lens blur,
// sensor noise and JPEG re-compression.
#pragma once

#include <Eigen/Core>
#include <cstdint>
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
  float specular = 0.0f;                    // Blinn-Phong highlight strength; 0: Lambertian only
  float shininess = 32.0f;                  // Blinn-Phong exponent (> 0)
  Eigen::Vector3f color{1.0f, 1.0f, 1.0f};  // RGB of the light, multiplies every term
};

// What a camera adds to an image, applied in the order light goes through it: optical blur,
// sensor noise, then the encoder. Every field at 0 leaves the image unchanged.
struct SensorEffects {
  double blur_sigma = 0;   // Gaussian blur, pixels (e.g. defocus; it also softens the
                           // renderer's aliased object edges as a lens would)
  double noise_sigma = 0;  // additive zero-mean noise per channel, in 0..255 units
  int jpeg_quality = 0;    // re-compress as JPEG at this quality (1..100); 0: no
  uint64_t seed = 0;       // the noise's; the same seed gives the same bytes
};

// In place on an RGB image. Throws std::invalid_argument for negative or non-finite sigmas,
// a quality outside 0..100 or a non-RGB image.
void apply_sensor_effects(Image& image, const SensorEffects& effects);

// The parts of apply_sensor_effects, exposed for tests and for callers that want only one.
void gaussian_blur(Image& image, double sigma);
void add_noise(Image& image, double sigma, uint64_t seed);
void jpeg_recompress(Image& image, int quality);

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
  // mesh, bad indices, missing vertex colours, a zero light direction, a shininess <= 0 or
  // a bad image.
  void render(const Image& background, const pose::Intrinsics& K,
              const std::vector<RenderObject>& objects, const Light& light, RenderResult& out);

 private:
  void draw_object(int id, const RenderObject& obj, const pose::Intrinsics& K,
                   const Eigen::Vector3d& light_dir, const Light& light, RenderResult& out);

  double z_near_;
  Eigen::Matrix3Xd cam_;  // (3, V) camera-frame vertices of the current object
};

}  // namespace cullnet::render
