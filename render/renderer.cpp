#include "render/renderer.h"

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "render/clip.h"

namespace cullnet::render {

Renderer::Renderer(double z_near) : z_near_(z_near) {
  if (!(z_near > 0) || !std::isfinite(z_near))
    throw std::invalid_argument("Renderer: z_near must be > 0, got " + std::to_string(z_near));
}

void Renderer::render(const Image& background, const pose::Intrinsics& K,
                      const std::vector<RenderObject>& objects, const Light& light,
                      RenderResult& out) {
  if (background.channels != 3 || background.width <= 0 || background.height <= 0 ||
      background.width > raster::kMaxWindow || background.height > raster::kMaxWindow ||
      background.data.size() != static_cast<size_t>(background.width) * background.height * 3)
    throw std::invalid_argument("Renderer: background must be a non-empty RGB image, got " +
                                std::to_string(background.width) + " x " +
                                std::to_string(background.height) + " x " +
                                std::to_string(background.channels));
  if (!(light.direction.norm() > 0) || !light.direction.allFinite())
    throw std::invalid_argument("Renderer: light direction must be non-zero and finite");
  if (!std::isfinite(K.fx) || !std::isfinite(K.fy) || !(K.fx > 0) || !(K.fy > 0))
    throw std::invalid_argument("Renderer: bad intrinsics fx=" + std::to_string(K.fx));
  const int W = background.width, H = background.height;
  const size_t N = static_cast<size_t>(W) * H;
  out.rgb = background;
  out.depth.assign(N, std::numeric_limits<float>::infinity());
  out.object_id.assign(N, -1);
  out.full_masks.resize(objects.size());
  out.visible_masks.resize(objects.size());
  const Eigen::Vector3d l = light.direction.normalized();
  for (size_t o = 0; o < objects.size(); ++o) {
    out.full_masks[o].reset(PixelBox::of_size(W, H));
    draw_object(static_cast<int>(o), objects[o], K, l, light, out);
    out.full_masks[o].bbox = tight_bbox(out.full_masks[o]);
  }
  for (size_t o = 0; o < objects.size(); ++o) out.visible_masks[o].reset(PixelBox::of_size(W, H));
  for (size_t i = 0; i < N; ++i)
    if (out.object_id[i] >= 0) out.visible_masks[out.object_id[i]].data[i] = 1;
  for (Mask& m : out.visible_masks) m.bbox = tight_bbox(m);
}

void Renderer::draw_object(int id, const RenderObject& obj, const pose::Intrinsics& K,
                           const Eigen::Vector3d& l, const Light& light, RenderResult& out) {
  if (!obj.mesh)
    throw std::invalid_argument("Renderer: object " + std::to_string(id) + " has no mesh");
  const pose::Mesh& mesh = *obj.mesh;
  const Eigen::Index V = mesh.vertices.cols();
  const bool vertex_colors = obj.material.use_vertex_colors;
  if (vertex_colors && mesh.colors.cols() != V)
    throw std::invalid_argument(
        "Renderer: object " + std::to_string(id) + " asks for vertex colours but its mesh has " +
        std::to_string(mesh.colors.cols()) + " for " + std::to_string(V) + " vertices");
  // The same camera transform as the mask rasteriser (render/clip.h), so the full mask
  // equals MaskRasterizer's bit for bit.
  cam_.resize(3, V);
  for (Eigen::Index v = 0; v < V; ++v)
    cam_.col(v) = to_camera(obj.pose, mesh.vertices(0, v), mesh.vertices(1, v), mesh.vertices(2, v));
  if (!cam_.allFinite())
    throw std::invalid_argument("Renderer: object " + std::to_string(id) +
                                ": vertices or pose are not finite");

  const int W = out.rgb.width, H = out.rgb.height;
  const ClipPlanes planes(K, z_near_, -raster::kGuardBand, W + raster::kGuardBand,
                          -raster::kGuardBand, H + raster::kGuardBand);
  uint8_t* full = out.full_masks[id].data.data();
  const Eigen::Vector3f flat = obj.material.flat_color;

  // One screen triangle of clipped vertices c[0..2] (camera frame, with albedo), shaded
  // with the face factor `shade`.
  auto draw = [&](const ClipVertex c[3], float shade) {
    raster::FixedPoint f[3];
    for (int k = 0; k < 3; ++k) f[k] = project_fixed(K, c[k].p, 0, 0);
    raster::TriangleSetup s;
    if (!raster::setup_triangle(f, W, H, false, s)) return;
    const double inv_area = 1.0 / static_cast<double>(s.area2);
    float inv_z[3];
    Eigen::Vector3f a_over_z[3];
    for (int k = 0; k < 3; ++k) {
      const ClipVertex& v = c[s.order[k]];
      inv_z[k] = static_cast<float>(1.0 / v.p.z());
      a_over_z[k] = v.color * inv_z[k];
    }
    for (int y = s.ymin; y <= s.ymax; ++y) {
      int64_t e[3];
      for (int k = 0; k < 3; ++k) e[k] = s.A[k] * s.xmin + s.B[k] * y + s.C[k];
      for (int x = s.xmin; x <= s.xmax; ++x, e[0] += s.A[0], e[1] += s.A[1], e[2] += s.A[2]) {
        if ((e[0] | e[1] | e[2]) < 0) continue;
        const size_t p = static_cast<size_t>(y) * W + x;
        full[p] = 1;
        // Screen-space barycentrics (bias added back), then perspective correction.
        float lam[3];
        for (int k = 0; k < 3; ++k)
          lam[k] = static_cast<float>(static_cast<double>(e[k] + s.bias[k]) * inv_area);
        const float w = lam[0] * inv_z[0] + lam[1] * inv_z[1] + lam[2] * inv_z[2];
        const float z = 1.0f / w;
        if (!(z < out.depth[p])) continue;
        out.depth[p] = z;
        out.object_id[p] = id;
        const Eigen::Vector3f albedo =
            (lam[0] * a_over_z[0] + lam[1] * a_over_z[1] + lam[2] * a_over_z[2]) * z;
        uint8_t* rgb = &out.rgb.data[3 * p];
        for (int k = 0; k < 3; ++k) {
          const float v = std::min(1.0f, std::max(0.0f, albedo[k] * shade));
          rgb[k] = static_cast<uint8_t>(std::lround(v * 255.0f));
        }
      }
    }
  };

  const Eigen::Index T = mesh.triangles.cols();
  for (Eigen::Index t = 0; t < T; ++t) {
    int idx[3];
    for (int k = 0; k < 3; ++k) {
      idx[k] = mesh.triangles(k, t);
      if (idx[k] < 0 || idx[k] >= V)
        throw std::invalid_argument("Renderer: object " + std::to_string(id) + " triangle " +
                                    std::to_string(t) + " has a vertex index outside [0, " +
                                    std::to_string(V) + ")");
    }
    ClipVertex c[3];
    for (int k = 0; k < 3; ++k)
      c[k] = {cam_.col(idx[k]), vertex_colors ? Eigen::Vector3f(mesh.colors.col(idx[k])) : flat};
    if (c[0].p.z() < z_near_ && c[1].p.z() < z_near_ && c[2].p.z() < z_near_) continue;
    // Face normal (outward for counter-clockwise faces), turned towards the camera.
    Eigen::Vector3d n = (c[1].p - c[0].p).cross(c[2].p - c[0].p);
    // A face degenerate in 3D may still cover a pixel after snapping, as it does in the
    // mask rasteriser: it is drawn with ambient light only.
    const double len = n.norm();
    n = len > 0 ? Eigen::Vector3d(n / len) : Eigen::Vector3d::Zero();
    if (n.dot(c[0].p) > 0) n = -n;
    const float shade = light.ambient + light.diffuse * static_cast<float>(std::max(0.0, n.dot(l)));
    if (planes.inside(c[0].p) && planes.inside(c[1].p) && planes.inside(c[2].p)) {
      draw(c, shade);
      continue;
    }
    ClipVertex poly[kMaxClipVertices];
    const int m = clip_triangle(c, planes, poly);
    for (int j = 1; j + 1 < m; ++j) {
      const ClipVertex tri[3] = {poly[0], poly[j], poly[j + 1]};
      draw(tri, shade);
    }
  }
}

}  // namespace cullnet::render
