// `cullnet synth`: renders a synthetic training set of one mesh in the BOP layout
// (data/synth.h).
#include <Eigen/Core>
#include <chrono>
#include <cstdio>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>

#include "commands.h"
#include "data/synth.h"
#include "pose/mesh.h"

namespace cullnet::app {
namespace {

struct SynthArgs {
  std::string mesh, out, backgrounds, size = "640x480", camera, up = "z", elevation = "-90,90";
  int count = 0, obj_id = 1;
  uint64_t seed = 0;
  double mesh_scale = 1.0, split_test = 0.2, min_fill = 0.25, max_fill = 0.6, inplane = 180;
  bool symmetric = false, jpeg = false, quiet = false, no_effects = false;
};

void parse_size(const std::string& s, int& w, int& h) {
  char x = 0;
  std::istringstream in(s);
  if (!(in >> w >> x >> h) || x != 'x' || w <= 0 || h <= 0 || !in.eof())
    throw std::invalid_argument("--size: expected WIDTHxHEIGHT (e.g. 640x480), got \"" + s + "\"");
}

pose::Intrinsics parse_camera(const std::string& s) {
  pose::Intrinsics K;
  char c1 = 0, c2 = 0, c3 = 0;
  std::istringstream in(s);
  if (!(in >> K.fx >> c1 >> K.fy >> c2 >> K.cx >> c3 >> K.cy) || c1 != ',' || c2 != ',' ||
      c3 != ',' || !in.eof() || !(K.fx > 0 && K.fy > 0))
    throw std::invalid_argument(
        "--camera: expected fx,fy,cx,cy with positive focal lengths, got \"" + s + "\"");
  return K;
}

// "x", "-y", ... or "ux,uy,uz".
Eigen::Vector3d parse_up(const std::string& s) {
  const std::string axes = "xyz";
  const bool neg = !s.empty() && s[0] == '-';
  if (s.size() == (neg ? 2u : 1u) && axes.find(s.back()) != std::string::npos) {
    Eigen::Vector3d u = Eigen::Vector3d::Zero();
    u[static_cast<int>(axes.find(s.back()))] = neg ? -1 : 1;
    return u;
  }
  Eigen::Vector3d u;
  char c1 = 0, c2 = 0;
  std::istringstream in(s);
  if (!(in >> u.x() >> c1 >> u.y() >> c2 >> u.z()) || c1 != ',' || c2 != ',' || !in.eof() ||
      !(u.norm() > 0))
    throw std::invalid_argument(
        "--up: expected an axis (x, y, z, -x, -y, -z) or a non-zero "
        "vector ux,uy,uz, got \"" +
        s + "\"");
  return u;
}

void parse_range(const std::string& s, double& lo, double& hi) {
  char c = 0;
  std::istringstream in(s);
  if (!(in >> lo >> c >> hi) || c != ',' || !in.eof() || !(lo >= -90 && lo < hi && hi <= 90))
    throw std::invalid_argument(
        "--elevation: expected MIN,MAX degrees with -90 <= MIN < MAX <= 90, got \"" + s + "\"");
}

void run_synth(const SynthArgs& a) {
  data::SynthOptions opt;
  opt.count = a.count;
  opt.seed = a.seed;
  parse_size(a.size, opt.width, opt.height);
  if (!a.camera.empty()) {
    opt.K = parse_camera(a.camera);
  } else {
    // LINEMOD's camera, scaled to the requested size.
    const double sx = opt.width / 640.0, sy = opt.height / 480.0;
    opt.K = {opt.K.fx * sx, opt.K.fy * sy, (opt.K.cx + 0.5) * sx - 0.5,
             (opt.K.cy + 0.5) * sy - 0.5};
  }
  opt.test_fraction = a.split_test;
  opt.backgrounds = a.backgrounds;
  opt.obj_id = a.obj_id;
  opt.symmetric = a.symmetric;
  opt.min_fill = a.min_fill;
  opt.max_fill = a.max_fill;
  opt.jpeg = a.jpeg;
  opt.effects = !a.no_effects;
  opt.up = parse_up(a.up);
  parse_range(a.elevation, opt.elevation_min, opt.elevation_max);
  opt.inplane_max = a.inplane;
  const auto start = std::chrono::steady_clock::now();
  auto last = start;
  if (!a.quiet) {
    opt.progress = [&](int done, int total) {
      const auto now = std::chrono::steady_clock::now();
      if (done != total && now - last < std::chrono::seconds(1)) return;
      last = now;
      const double s = std::chrono::duration<double>(now - start).count();
      std::fprintf(stderr, "\rsynth: %d/%d images (%.1f images/s)%s", done, total, done / s,
                   done == total ? "\n" : "");
      std::fflush(stderr);
    };
  }
  const pose::Mesh mesh = pose::load_mesh(a.mesh, a.mesh_scale);
  const data::SynthSummary sum = data::synthesize(mesh, a.out, opt);
  std::printf("synth: wrote %d train + %d test images to %s in %.1f s (%.2f images/s)\n", sum.train,
              sum.test, a.out.c_str(), sum.seconds, (sum.train + sum.test) / sum.seconds);
}

}  // namespace

void add_synth_command(CLI::App& app) {
  auto args = std::make_shared<SynthArgs>();
  CLI::App* cmd = app.add_subcommand(
      "synth",
      "Render a synthetic dataset of one mesh (random views over the sphere or a range of "
      "elevations, random light, "
      "random or procedural backgrounds, highlights, light colour, camera blur, noise and "
      "JPEG) in the BOP layout: camera.json, models/, "
      "train/000001/ and test/000001/ with rgb/, mask/, mask_visib/ and scene_*.json");
  cmd->add_option("--mesh", args->mesh, "mesh file (PLY/OBJ/3DS/... via assimp)")->required();
  cmd->add_option("--out", args->out, "output folder (BOP layout)")->required();
  cmd->add_option("--count", args->count, "number of images (train + test)")
      ->required()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--seed", args->seed, "random seed; the same seed gives identical files")
      ->capture_default_str();
  cmd->add_option("--backgrounds", args->backgrounds,
                  "folder of photographs, read recursively (JPEG/PNG/WebP; several folders "
                  "separated by ':'), e.g. /usr/share/backgrounds/mate/nature (Debian "
                  "mate-backgrounds; add :/usr/share/wallpapers for plasma-workspace-wallpapers); "
                  "default: procedural noise, gradients, shapes");
  cmd->add_option("--size", args->size, "image size WIDTHxHEIGHT")->capture_default_str();
  cmd->add_option("--camera", args->camera,
                  "intrinsics fx,fy,cx,cy in pixels (default: LINEMOD's, scaled to --size)");
  cmd->add_option("--mesh-scale", args->mesh_scale,
                  "factor from the file's units to metres: BOP/LINEMOD-BOP .ply in mm: 0.001; "
                  "Debian glmark2-data meshes (arbitrary units), for ~15 cm objects like "
                  "LINEMOD's: horse.3ds 0.08, cat.3ds 0.03, bunny.obj 0.06")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--split-test", args->split_test, "fraction of the images in the test split")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  cmd->add_option("--obj-id", args->obj_id, "object id written to the BOP files")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--min-fill", args->min_fill,
                  "smallest object size (bounding sphere) as a fraction of min(width, height)")
      ->capture_default_str();
  cmd->add_option("--max-fill", args->max_fill, "largest object size, same unit")
      ->capture_default_str();
  cmd->add_option("--up", args->up,
                  "the object's up axis in the mesh's frame: x, y, z, -x, -y, -z or ux,uy,uz")
      ->capture_default_str();
  cmd->add_option("--elevation", args->elevation,
                  "camera elevation range MIN,MAX in degrees above the plane normal to --up "
                  "(-90,90: the whole sphere; LINEMOD-like tabletop views: 0,80)")
      ->capture_default_str();
  cmd->add_option("--inplane", args->inplane,
                  "largest in-plane rotation in degrees away from an upright view (180: any)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 180.0));
  cmd->add_flag("--symmetric", args->symmetric, "mark the object symmetric in models_info.json");
  cmd->add_flag("--jpeg", args->jpeg, "write rgb/ as JPEG instead of PNG");
  cmd->add_flag("--no-effects", args->no_effects,
                "Lambertian white light only: no highlights, light colour, blur, noise or JPEG "
                "re-compression (the plain renders)");
  cmd->add_flag("--quiet", args->quiet, "no progress on stderr");
  cmd->callback([args] { run_synth(*args); });
}

}  // namespace cullnet::app
