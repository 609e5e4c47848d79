// Helpers for the data tests: a temporary folder and a small BOP dataset whose images
// carry a coloured marker at the projection of each object's box centre.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "data/bop.h"
#include "data/bop_writer.h"
#include "data/dataset.h"
#include "data/random.h"
#include "pose/rotation.h"
#include "render/image.h"
#include "render/primitives.h"
#include "tests/sanitized.h"

namespace cullnet::data::testing {

using cullnet::test::sanitized;

class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    path_ = std::filesystem::temp_directory_path() /
            ("cullnet_data_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  std::string str() const { return path_.string(); }
  std::filesystem::path path() const { return path_; }

 private:
  std::filesystem::path path_;
};

inline ObjectInfo box_object(int id) {
  ObjectInfo o;
  o.id = id;
  o.min = Eigen::Vector3d(-0.04, -0.03, -0.02);
  o.size = Eigen::Vector3d(0.08, 0.06, 0.04);
  o.diameter = o.size.norm();
  return o;
}

inline const pose::Intrinsics kTestK{572.4114, 573.57043, 325.2611, 242.04899};
constexpr int kMarker = 3;  // marker half-size, pixels

// A random pose whose box centre projects inside the image with a margin.
inline pose::Pose random_pose(Rng& rng, int w, int h, const pose::Intrinsics& K) {
  pose::Pose p;
  std::mt19937_64 g(rng.next());
  p.R = pose::random_rotation(g);
  const double z = rng.uniform(0.5, 1.0);
  const double u = rng.uniform(0.3, 0.7) * w, v = rng.uniform(0.3, 0.7) * h;
  p.t = Eigen::Vector3d((u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z);
  return p;
}

// Writes <root>/{camera.json, models/models_info.json, <split>/000001/...} with `n`
// textured-noise images of w x h, one instance each (object 1), a red square marker and
// a matching mask_visib square at the projected box centre. Returns the poses written.
inline std::vector<pose::Pose> write_marker_dataset(const std::string& root,
                                                    const std::string& split, int n, int w, int h,
                                                    uint64_t seed) {
  namespace fs = std::filesystem;
  const ObjectInfo obj = box_object(1);
  write_bop_camera(root, kTestK, w, h);
  write_bop_models_info(root, {obj});
  const fs::path scene = fs::path(root) / split / "000001";
  fs::create_directories(scene / "rgb");
  fs::create_directories(scene / "mask_visib");
  Rng rng(seed);
  std::vector<BopFrame> frames;
  std::vector<pose::Pose> poses;
  for (int i = 0; i < n; ++i) {
    const pose::Pose p = random_pose(rng, w, h, kTestK);
    const Eigen::Vector2d c = pose::project(kTestK, p, Eigen::Vector3d(obj.min + 0.5 * obj.size));
    render::Image im(w, h, 3), mask(w, h, 1);
    for (auto& v : im.data) v = static_cast<uint8_t>(60 + rng.below(60));  // dim grey noise
    const int cx = static_cast<int>(std::lround(c.x())), cy = static_cast<int>(std::lround(c.y()));
    for (int y = cy - kMarker; y <= cy + kMarker; ++y)
      for (int x = cx - kMarker; x <= cx + kMarker; ++x) {
        uint8_t* px = im.pixel(x, y);
        px[0] = 250, px[1] = 10, px[2] = 10;
        mask.pixel(x, y)[0] = 255;
      }
    char name[32];
    std::snprintf(name, sizeof name, "%06d", i);
    render::save_image((scene / "rgb" / (std::string(name) + ".png")).string(), im);
    render::save_image((scene / "mask_visib" / (std::string(name) + "_000000.png")).string(), mask);
    BopFrame f;
    f.image_id = i;
    f.K = kTestK;
    BopFrame::Gt gt;
    gt.obj_id = 1;
    gt.pose = p;
    gt.px_count_all = gt.px_count_visib = (2 * kMarker + 1) * (2 * kMarker + 1);
    f.gts.push_back(gt);
    frames.push_back(f);
    poses.push_back(p);
  }
  write_bop_scene(scene.string(), frames);
  return poses;
}

// A rotation as BOP stores it: every entry rounded to `decimals` decimals.
inline Eigen::Matrix3d rounded(const Eigen::Matrix3d& R, int decimals) {
  const double f = std::pow(10.0, decimals);
  return (R * f).array().round().matrix() / f;
}

// R times a symmetric positive-definite stretch (a on the diagonal, b off it in x-y): the
// polar decomposition of the result is R * S, so its nearest rotation is exactly R. With
// a = 0.00465, b = 0.002: max |M^T M - I| about 1e-2 and det M about 1.014, the worst that
// public BOP files hold.
inline Eigen::Matrix3d stretched(const Eigen::Matrix3d& R, double a, double b) {
  Eigen::Matrix3d S = (1 + a) * Eigen::Matrix3d::Identity();
  S(0, 1) = S(1, 0) = b;
  return R * S;
}

// The Occlusion LINEMOD (LM-O) test split as BOP distributes it, small: its eight objects
// (1 5 6 8 9 10 11 12; 10 and 11 symmetric), box models in mm with vertex colours, the
// LINEMOD camera, one scene 000002 of `n` images with one instance of every object each,
// except that image 1 has no object 5. Rotations are rounded to 8 decimals, visibility
// fractions range down to 0, and the files carry the keys the reader does not use
// (depth_scale, cam_R_w2c, cam_t_w2c, elev, mode, bbox_*, px_count_*, test_targets_bop19).
// Even images are PNG, odd ones JPEG, w x h (real: 640 x 480; camera.json says w x h).
struct LmoFixture {
  std::vector<int> objects = {1, 5, 6, 8, 9, 10, 11, 12};
  // poses[image][obj_id], the unrounded truth (metres).
  std::vector<std::map<int, pose::Pose>> poses;
  std::vector<std::map<int, double>> visib;  // visib_fract[image][obj_id]
  std::filesystem::path scene;               // <root>/test/000002
};

inline LmoFixture write_lmo_like_dataset(const std::string& root, int n, int w, int h,
                                         uint64_t seed) {
  namespace fs = std::filesystem;
  using nlohmann::json;
  LmoFixture fx;
  fx.scene = fs::path(root) / "test" / "000002";
  fs::create_directories(fx.scene / "rgb");
  fs::create_directories(fs::path(root) / "models");
  const pose::Intrinsics& K = kTestK;
  auto save = [](const fs::path& p, const json& j) { std::ofstream(p) << j.dump(1); };
  save(fs::path(root) / "camera.json", {{"cx", K.cx},
                                        {"cy", K.cy},
                                        {"depth_scale", 1.0},
                                        {"fx", K.fx},
                                        {"fy", K.fy},
                                        {"height", h},
                                        {"width", w}});
  json info = json::object();
  for (int id : fx.objects) {
    const double s = 0.03 + 0.005 * id;  // half-size, metres
    pose::Mesh m = render::make_box({-s, -0.8 * s, -0.6 * s}, {s, 0.8 * s, 0.6 * s});
    m.colors = Eigen::Matrix3Xf::Constant(3, m.vertices.cols(), 0.5f);
    write_ply(bop_model_path(root, id), m, 1000.0);
    json e = {{"diameter", 2000 * Eigen::Vector3d(s, 0.8 * s, 0.6 * s).norm()},
              {"min_x", -1000 * s},
              {"min_y", -800 * s},
              {"min_z", -600 * s},
              {"size_x", 2000 * s},
              {"size_y", 1600 * s},
              {"size_z", 1200 * s}};
    if (id == 10 || id == 11)  // eggbox, glue: a discrete symmetry (180 deg about z)
      e["symmetries_discrete"] = {{-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}};
    info[std::to_string(id)] = e;
  }
  save(fs::path(root) / "models" / "models_info.json", info);

  Rng rng(seed);
  json jcam = json::object(), jgt = json::object(), jinfo = json::object(), targets = json::array();
  fx.poses.resize(static_cast<size_t>(n));
  fx.visib.resize(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) {
    const std::string key = std::to_string(i);
    jcam[key] = {{"cam_K", {K.fx, 0.0, K.cx, 0.0, K.fy, K.cy, 0.0, 0.0, 1.0}},
                 {"cam_R_w2c", {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0}},
                 {"cam_t_w2c", {0.0, 0.0, 0.0}},
                 {"depth_scale", 1.0},
                 {"elev", 45},
                 {"mode", 0}};
    json gts = json::array(), infos = json::array();
    int k = 0;
    for (int id : fx.objects) {
      if (i == 1 && id == 5) continue;
      const pose::Pose p = random_pose(rng, w, h, K);
      const Eigen::Matrix3d R = rounded(p.R, 8);
      json r = json::array();
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) r.push_back(R(a, b));  // row-major
      gts.push_back({{"cam_R_m2c", r},
                     {"cam_t_m2c", {1000 * p.t.x(), 1000 * p.t.y(), 1000 * p.t.z()}},
                     {"obj_id", id}});
      const double vf = (k % 4 == 3) ? 0.0 : 1.0 - 0.3 * (k % 4);  // 1, 0.7, 0.4, 0
      infos.push_back({{"bbox_obj", {10, 10, 20, 20}},
                       {"bbox_visib", vf > 0 ? json{10, 10, 20, 20} : json{-1, -1, -1, -1}},
                       {"px_count_all", 400},
                       {"px_count_valid", 400},
                       {"px_count_visib", static_cast<int>(400 * vf)},
                       {"visib_fract", vf}});
      fx.poses[static_cast<size_t>(i)][id] = p;
      fx.visib[static_cast<size_t>(i)][id] = vf;
      targets.push_back({{"im_id", i}, {"inst_count", 1}, {"obj_id", id}, {"scene_id", 2}});
      ++k;
    }
    jgt[key] = gts;
    jinfo[key] = infos;
    render::Image im(w, h, 3);
    for (auto& v : im.data) v = static_cast<uint8_t>(rng.below(200));
    char name[32];
    std::snprintf(name, sizeof name, "%06d.%s", i, i % 2 ? "jpg" : "png");
    render::save_image((fx.scene / "rgb" / name).string(), im);
  }
  save(fx.scene / "scene_camera.json", jcam);
  save(fx.scene / "scene_gt.json", jgt);
  save(fx.scene / "scene_gt_info.json", jinfo);
  save(fs::path(root) / "test_targets_bop19.json", targets);
  return fx;
}

}  // namespace cullnet::data::testing
