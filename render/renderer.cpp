#include "render/renderer.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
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
  if (!(light.shininess > 0) || !std::isfinite(light.shininess) || !std::isfinite(light.specular) ||
      !light.color.allFinite())
    throw std::invalid_argument(
        "Renderer: light shininess must be > 0, specular and colour finite");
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
    cam_.col(v) =
        to_camera(obj.pose, mesh.vertices(0, v), mesh.vertices(1, v), mesh.vertices(2, v));
  if (!cam_.allFinite())
    throw std::invalid_argument("Renderer: object " + std::to_string(id) +
                                ": vertices or pose are not finite");

  const int W = out.rgb.width, H = out.rgb.height;
  const ClipPlanes planes(K, z_near_, -raster::kGuardBand, W + raster::kGuardBand,
                          -raster::kGuardBand, H + raster::kGuardBand);
  uint8_t* full = out.full_masks[id].data.data();
  const Eigen::Vector3f flat = obj.material.flat_color;

  const bool glossy = light.specular > 0;
  const Eigen::Vector3f light_color = light.color;
  const Eigen::Vector3f l_f = l.cast<float>();
  const float inv_fx = static_cast<float>(1.0 / K.fx), inv_fy = static_cast<float>(1.0 / K.fy);
  const float kcx = static_cast<float>(K.cx), kcy = static_cast<float>(K.cy);

  // One screen triangle of clipped vertices c[0..2] (camera frame, with albedo), shaded
  // with the face factor `shade` (ambient + diffuse n . l) and, when glossy and lit
  // (n . l > 0), a per-pixel Blinn-Phong highlight about the face normal n.
  auto draw = [&](const ClipVertex c[3], float shade, const Eigen::Vector3f& n, bool lit) {
    const Eigen::Vector3f diffuse_rgb = light_color * shade;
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
        // The highlight: v is minus the pixel's viewing ray (the camera sits at the origin).
        float spec = 0.0f;
        if (glossy && lit) {
          const Eigen::Vector3f ray((x - kcx) * inv_fx, (y - kcy) * inv_fy, 1.0f);
          const Eigen::Vector3f h = l_f - ray.normalized();
          const float hn = h.norm();
          const float nh = hn > 0 ? n.dot(h) / hn : 0.0f;
          if (nh > 0) spec = light.specular * std::pow(nh, light.shininess);
        }
        uint8_t* rgb = &out.rgb.data[3 * p];
        for (int k = 0; k < 3; ++k) {
          const float v =
              std::min(1.0f, std::max(0.0f, albedo[k] * diffuse_rgb[k] + spec * light_color[k]));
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
    const double nl = n.dot(l);
    const float shade = light.ambient + light.diffuse * static_cast<float>(std::max(0.0, nl));
    const Eigen::Vector3f nf = n.cast<float>();
    if (planes.inside(c[0].p) && planes.inside(c[1].p) && planes.inside(c[2].p)) {
      draw(c, shade, nf, nl > 0);
      continue;
    }
    ClipVertex poly[kMaxClipVertices];
    const int m = clip_triangle(c, planes, poly);
    for (int j = 1; j + 1 < m; ++j) {
      const ClipVertex tri[3] = {poly[0], poly[j], poly[j + 1]};
      draw(tri, shade, nf, nl > 0);
    }
  }
}

namespace {

void check_rgb(const Image& image, const char* what) {
  if (image.channels != 3 || image.width <= 0 || image.height <= 0 ||
      image.data.size() != static_cast<size_t>(image.width) * image.height * 3)
    throw std::invalid_argument(std::string(what) + ": needs a non-empty RGB image");
}

uint64_t splitmix64(uint64_t& state) {
  uint64_t z = (state += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

}  // namespace

void gaussian_blur(Image& image, double sigma) {
  check_rgb(image, "gaussian_blur");
  if (!(sigma >= 0) || !std::isfinite(sigma))
    throw std::invalid_argument("gaussian_blur: sigma must be >= 0 and finite");
  const int r = static_cast<int>(std::ceil(3 * sigma));
  if (r == 0) return;
  std::vector<float> w(2 * r + 1);
  float total = 0;
  for (int k = -r; k <= r; ++k)
    total += w[k + r] = static_cast<float>(std::exp(-0.5 * k * k / (sigma * sigma)));
  for (float& v : w) v /= total;
  // Separable: rows into floats, then columns back to bytes; borders clamp to the edge.
  const int W = image.width, H = image.height;
  std::vector<float> tmp(static_cast<size_t>(W) * H * 3);
  for (int y = 0; y < H; ++y) {
    const uint8_t* src = image.pixel(0, y);
    float* dst = &tmp[static_cast<size_t>(y) * W * 3];
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < 3; ++c) {
        float acc = 0;
        for (int k = -r; k <= r; ++k) acc += w[k + r] * src[3 * std::clamp(x + k, 0, W - 1) + c];
        dst[3 * x + c] = acc;
      }
  }
  std::vector<float> acc(static_cast<size_t>(W) * 3);
  for (int y = 0; y < H; ++y) {
    std::fill(acc.begin(), acc.end(), 0.0f);
    for (int k = -r; k <= r; ++k) {
      const float* row = &tmp[static_cast<size_t>(std::clamp(y + k, 0, H - 1)) * W * 3];
      const float wk = w[k + r];
      for (size_t i = 0; i < acc.size(); ++i) acc[i] += wk * row[i];
    }
    uint8_t* dst = image.pixel(0, y);
    for (size_t i = 0; i < acc.size(); ++i)
      dst[i] = static_cast<uint8_t>(std::clamp(acc[i] + 0.5f, 0.0f, 255.0f));
  }
}

void add_noise(Image& image, double sigma, uint64_t seed) {
  check_rgb(image, "add_noise");
  if (!(sigma >= 0) || !std::isfinite(sigma))
    throw std::invalid_argument("add_noise: sigma must be >= 0 and finite");
  if (sigma == 0) return;
  // Approximately Gaussian: the sum of four uniforms (Irwin-Hall, variance 1/3) from one
  // 64-bit draw, centred and scaled to unit variance; one draw per value keeps it cheap.
  const float scale = static_cast<float>(sigma * std::sqrt(3.0) / 65536.0);
  uint64_t state = seed;
  for (uint8_t& v : image.data) {
    const uint64_t z = splitmix64(state);
    const float sum =
        static_cast<float>((z & 0xFFFF) + ((z >> 16) & 0xFFFF) + ((z >> 32) & 0xFFFF) + (z >> 48)) -
        2.0f * 65535.0f;
    v = static_cast<uint8_t>(std::clamp(v + sum * scale + 0.5f, 0.0f, 255.0f));
  }
}

void jpeg_recompress(Image& image, int quality) {
  check_rgb(image, "jpeg_recompress");
  if (quality < 0 || quality > 100)
    throw std::invalid_argument("jpeg_recompress: quality must be in 0..100");
  if (quality == 0) return;
  // OpenCV's codecs take BGR.
  cv::Mat bgr(image.height, image.width, CV_8UC3);
  for (int y = 0; y < image.height; ++y) {
    const uint8_t* s = image.pixel(0, y);
    uint8_t* d = bgr.ptr<uint8_t>(y);
    for (int x = 0; x < image.width; ++x)
      d[3 * x] = s[3 * x + 2], d[3 * x + 1] = s[3 * x + 1], d[3 * x + 2] = s[3 * x];
  }
  std::vector<uint8_t> bytes;
  if (!cv::imencode(".jpg", bgr, bytes, {cv::IMWRITE_JPEG_QUALITY, quality}))
    throw std::runtime_error("jpeg_recompress: JPEG encoding failed");
  const cv::Mat back = cv::imdecode(bytes, cv::IMREAD_COLOR);
  if (back.rows != image.height || back.cols != image.width || back.type() != CV_8UC3)
    throw std::runtime_error("jpeg_recompress: JPEG decoding failed");
  for (int y = 0; y < image.height; ++y) {
    const uint8_t* s = back.ptr<uint8_t>(y);
    uint8_t* d = image.pixel(0, y);
    for (int x = 0; x < image.width; ++x)
      d[3 * x] = s[3 * x + 2], d[3 * x + 1] = s[3 * x + 1], d[3 * x + 2] = s[3 * x];
  }
}

void apply_sensor_effects(Image& image, const SensorEffects& e) {
  gaussian_blur(image, e.blur_sigma);
  add_noise(image, e.noise_sigma, e.seed);
  jpeg_recompress(image, e.jpeg_quality);
}

}  // namespace cullnet::render
