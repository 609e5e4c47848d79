#include "data/synth_view.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace cullnet::data {
namespace {

// Any unit vector orthogonal to unit a.
Eigen::Vector3d orthogonal(const Eigen::Vector3d& a) {
  const Eigen::Vector3d e =
      std::abs(a.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  return a.cross(e).normalized();
}

Eigen::Vector3d uniform_sphere(Rng& rng) {
  const double z = rng.uniform(-1, 1), phi = rng.uniform(0, 2 * M_PI);
  const double s = std::sqrt(std::max(0.0, 1 - z * z));
  return {s * std::cos(phi), s * std::sin(phi), z};
}

// Uniform over the zone of the unit sphere with elevation in [lo, hi] degrees above the
// plane normal to unit `up`: the height along `up` is uniform in [sin lo, sin hi]
// (Archimedes), the azimuth uniform.
Eigen::Vector3d uniform_zone(const Eigen::Vector3d& up, double lo, double hi, Rng& rng) {
  const double deg = M_PI / 180;
  const double h = rng.uniform(std::sin(lo * deg), std::sin(hi * deg));
  const double phi = rng.uniform(0, 2 * M_PI);
  const double s = std::sqrt(std::max(0.0, 1 - h * h));
  const Eigen::Vector3d e1 = orthogonal(up), e2 = up.cross(e1);
  return s * (std::cos(phi) * e1 + std::sin(phi) * e2) + h * up;
}

bool full_sphere(const SynthOptions& o) {
  return o.elevation_min <= -90 && o.elevation_max >= 90;
}

}  // namespace

// Signed distances of camera-frame point c to the four side planes of the view frustum
// through the image borders u = -0.5, u = W - 0.5, v = -0.5, v = H - 0.5; the sphere of
// radius r around c is inside the view when all are >= r.
bool sphere_in_view(const Eigen::Vector3d& c, double r, const SynthOptions& o) {
  const pose::Intrinsics& K = o.K;
  const Eigen::Vector3d n[4] = {{K.fx, 0, K.cx + 0.5},
                                {-K.fx, 0, o.width - 0.5 - K.cx},
                                {0, K.fy, K.cy + 0.5},
                                {0, -K.fy, o.height - 0.5 - K.cy}};
  for (const Eigen::Vector3d& p : n)
    if (p.normalized().dot(c) < r) return false;
  return true;
}

SynthRange synth_range(const Eigen::Matrix3Xd& vertices, const SynthOptions& opt) {
  if (vertices.cols() == 0) throw std::invalid_argument("synth: the mesh has no vertices");
  if (!(opt.min_fill > 0 && opt.min_fill < opt.max_fill && opt.max_fill < 1))
    throw std::invalid_argument("synth: need 0 < min_fill < max_fill < 1");
  if (opt.width <= 0 || opt.height <= 0 || !(opt.K.fx > 0 && opt.K.fy > 0))
    throw std::invalid_argument("synth: image size and focal lengths must be positive");
  if (!(opt.elevation_min >= -90 && opt.elevation_min < opt.elevation_max &&
        opt.elevation_max <= 90))
    throw std::invalid_argument(
        "synth: need -90 <= elevation_min < elevation_max <= 90 degrees, "
        "got " +
        std::to_string(opt.elevation_min) + ", " + std::to_string(opt.elevation_max));
  if (opt.effects &&
      !(opt.specular_min >= 0 && opt.specular_min <= opt.specular_max && opt.shininess_min > 0 &&
        opt.shininess_min <= opt.shininess_max && opt.tint_max >= 0 && opt.tint_max < 1 &&
        opt.blur_max >= 0 && opt.noise_max >= 0 && opt.jpeg_probability >= 0 &&
        opt.jpeg_probability <= 1 && opt.jpeg_quality_min >= 1 &&
        opt.jpeg_quality_min <= opt.jpeg_quality_max && opt.jpeg_quality_max <= 100))
    throw std::invalid_argument(
        "synth: look ranges must be ordered and non-negative (shininess > 0, tint < 1, "
        "JPEG quality in 1..100, probability in [0, 1])");
  if (!(opt.inplane_max >= 0 && opt.inplane_max <= 180))
    throw std::invalid_argument("synth: in-plane rotation limit must be in [0, 180] degrees, got " +
                                std::to_string(opt.inplane_max));
  if (!(opt.up.norm() > 0) || !opt.up.allFinite())
    throw std::invalid_argument("synth: the up axis must be a non-zero vector");
  const Eigen::Vector3d lo = vertices.rowwise().minCoeff(), hi = vertices.rowwise().maxCoeff();
  const Eigen::Vector3d c = 0.5 * (lo + hi);
  SynthRange r;
  r.radius = (vertices.colwise() - c).colwise().norm().maxCoeff();
  if (!(r.radius > 0)) throw std::invalid_argument("synth: the mesh has zero extent");
  // Projected radius f r / (z - r) (an upper bound of the sphere's image) equal to
  // fill * min(W, H) / 2  =>  z = r + 2 f r / (fill * min(W, H)).
  const double f = std::max(opt.K.fx, opt.K.fy), m = std::min(opt.width, opt.height);
  r.z_min = r.radius + 2 * f * r.radius / (opt.max_fill * m);
  r.z_max = r.radius + 2 * f * r.radius / (opt.min_fill * m);
  return r;
}

SynthView sample_view(const Eigen::Vector3d& box_centre, const SynthRange& range,
                      const SynthOptions& opt, Rng& rng) {
  SynthView v;
  const double z = rng.uniform(range.z_min, range.z_max);
  // Box centre c (camera frame): uniform over the pixels that keep the sphere in view.
  Eigen::Vector3d c(0, 0, z);
  bool placed = false;
  for (int attempt = 0; attempt < 100 && !placed; ++attempt) {
    const double u = rng.uniform(-0.5, opt.width - 0.5), w = rng.uniform(-0.5, opt.height - 0.5);
    c = Eigen::Vector3d((u - opt.K.cx) / opt.K.fx * z, (w - opt.K.cy) / opt.K.fy * z, z);
    placed = sphere_in_view(c, range.radius, opt);
  }
  if (!placed) c = Eigen::Vector3d(0, 0, z);  // on the optical axis: fits by choice of z_min
  // Rotation: the model-frame direction -s (s: where the camera sits) maps to the viewing
  // ray d through c; then a twist about d.
  const Eigen::Vector3d up = opt.up.normalized();
  const Eigen::Vector3d s = full_sphere(opt)
                                ? uniform_sphere(rng)
                                : uniform_zone(up, opt.elevation_min, opt.elevation_max, rng);
  const Eigen::Vector3d d = c.normalized();
  Eigen::Matrix3d A, B;  // columns: orthonormal frames in model and camera coordinates
  A.col(2) = -s;
  B.col(2) = d;
  if (opt.inplane_max >= 180) {
    const double twist = rng.uniform(0, 2 * M_PI);
    A.col(0) = orthogonal(A.col(2));
    B.col(0) = Eigen::AngleAxisd(twist, d) * orthogonal(d);
  } else {
    // Upright view: model "down" (-up, made orthogonal to the view direction) maps to the
    // camera's down (+y, made orthogonal to d), then a twist within +-inplane_max. When the
    // camera looks along up, any frame will do.
    const double twist = rng.uniform(-opt.inplane_max, opt.inplane_max) * M_PI / 180;
    Eigen::Vector3d down = -(up - up.dot(A.col(2)) * A.col(2));
    if (down.norm() < 1e-6) down = orthogonal(A.col(2));
    const Eigen::Vector3d cam_down = Eigen::Vector3d::UnitY() - d.y() * d;
    A.col(1) = down.normalized();
    A.col(0) = A.col(1).cross(A.col(2));
    B.col(1) = Eigen::AngleAxisd(twist, d) * cam_down.normalized();
    B.col(0) = B.col(1).cross(B.col(2));
  }
  A.col(1) = A.col(2).cross(A.col(0));
  B.col(1) = B.col(2).cross(B.col(0));
  v.pose.R = B * A.transpose();
  v.pose.t = c - v.pose.R * box_centre;
  // Light from the hemisphere facing the camera (camera frame z < 0 is towards it).
  v.light_dir = uniform_sphere(rng);
  if (v.light_dir.z() > 0) v.light_dir.z() = -v.light_dir.z();
  v.ambient = rng.uniform(opt.ambient_min, opt.ambient_max);
  v.diffuse = rng.uniform(opt.diffuse_min, opt.diffuse_max);
  return v;
}

SynthLook sample_look(const SynthOptions& opt, Rng& rng) {
  SynthLook look;
  if (!opt.effects) return look;
  look.specular = rng.uniform(opt.specular_min, opt.specular_max);
  look.shininess = std::exp(rng.uniform(std::log(opt.shininess_min), std::log(opt.shininess_max)));
  const double t = rng.uniform(-opt.tint_max, opt.tint_max);
  look.light_color = Eigen::Vector3d(1 + t, 1, 1 - t);
  look.blur_sigma = rng.uniform(0, opt.blur_max);
  look.noise_sigma = rng.uniform(0, opt.noise_max);
  const bool jpeg = rng.coin(opt.jpeg_probability);
  const int q = opt.jpeg_quality_min + static_cast<int>(rng.below(static_cast<uint64_t>(std::max(
                                           1, opt.jpeg_quality_max - opt.jpeg_quality_min + 1))));
  look.jpeg_quality = jpeg ? q : 0;
  look.noise_seed = rng.next();
  return look;
}

}  // namespace cullnet::data
