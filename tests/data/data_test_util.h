// Helpers for the data tests: a temporary folder and a small BOP dataset whose images
// carry a coloured marker at the projection of each object's box centre.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "data/bop_writer.h"
#include "data/dataset.h"
#include "data/random.h"
#include "pose/rotation.h"
#include "render/image.h"

namespace cullnet::data::testing {

inline bool sanitized() {
  return std::getenv("CULLNET_SANITIZED") != nullptr;
}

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

}  // namespace cullnet::data::testing
