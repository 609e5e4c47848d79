// A tiny BOP dataset the pipeline tests write themselves: a coloured box (its model in
// models/obj_000001.ply, millimetres) at random poses in front of the camera over noise,
// the object drawn as its rasterised silhouette with a per-image shade, plus masks.
// Deterministic for a seed. Written with data/bop_writer.h so data/bop.h reads it.
#pragma once

#include <filesystem>
#include <random>
#include <string>

#include "data/bop.h"
#include "data/bop_writer.h"
#include "data/dataset.h"
#include "nn/models/kpn.h"
#include "nn/models/network_file.h"
#include "pose/model_info.h"
#include "pose/rotation.h"
#include "render/image.h"
#include "render/mask_rasterizer.h"
#include "render/primitives.h"

namespace cullnet::test {

struct TinyDataset {
  std::string root;
  pose::Mesh mesh;  // metres
  pose::Intrinsics K;
  int width = 0, height = 0;
};

inline std::string scratch_dir(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("cullnet_pipeline_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

// `splits`: e.g. {{"train", 8}, {"test", 4}}.
inline TinyDataset make_tiny_dataset(const std::string& root,
                                     const std::vector<std::pair<std::string, int>>& splits,
                                     int width = 96, int height = 96, uint64_t seed = 1) {
  namespace fs = std::filesystem;
  TinyDataset d;
  d.root = root;
  d.width = width, d.height = height;
  d.K = {1.2 * width, 1.2 * width, (width - 1) / 2.0, (height - 1) / 2.0};
  d.mesh = render::make_box({-0.03, -0.025, -0.02}, {0.03, 0.025, 0.02});
  fs::create_directories(fs::path(root) / "models");
  data::write_bop_camera(root, d.K, width, height);
  const pose::ModelInfo mi = pose::compute_model_info(d.mesh);
  data::ObjectInfo info;
  info.id = 1;
  info.diameter = mi.diameter;
  info.min = mi.box_min;
  info.size = mi.box_max - mi.box_min;
  data::write_bop_models_info(root, {info});
  data::write_ply(data::bop_model_path(root, 1), d.mesh, 1000.0);

  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  render::MaskRasterizer raster;
  render::Mask mask;
  for (const auto& [split, count] : splits) {
    const fs::path scene = fs::path(root) / split / "000000";
    fs::create_directories(scene / "rgb");
    fs::create_directories(scene / "mask");
    fs::create_directories(scene / "mask_visib");
    std::vector<data::BopFrame> frames;
    for (int i = 0; i < count; ++i) {
      data::BopFrame f;
      f.image_id = i;
      f.K = d.K;
      data::BopFrame::Gt gt;
      gt.obj_id = 1;
      gt.pose.R = pose::random_rotation(rng);
      const double z = 0.35 + 0.15 * u(rng);
      gt.pose.t = Eigen::Vector3d((u(rng) - 0.5) * 0.1 * z, (u(rng) - 0.5) * 0.1 * z, z);
      raster.rasterize(d.mesh, d.K, gt.pose, render::PixelBox::of_size(width, height), mask);
      render::Image rgb(width, height, 3), m(width, height, 1);
      const uint8_t shade = static_cast<uint8_t>(150 + 100 * u(rng));
      for (int y = 0; y < height; ++y)
        for (int x = 0; x < width; ++x) {
          uint8_t* p = rgb.pixel(x, y);
          if (mask.at(x, y)) {
            p[0] = shade, p[1] = static_cast<uint8_t>(shade / 2), p[2] = 40;
            m.pixel(x, y)[0] = 255;
          } else {
            for (int c = 0; c < 3; ++c) p[c] = static_cast<uint8_t>(u(rng) * 120);
          }
        }
      char name[32];
      std::snprintf(name, sizeof name, "%06d", i);
      render::save_image((scene / "rgb" / (std::string(name) + ".png")).string(), rgb);
      render::save_image((scene / "mask" / (std::string(name) + "_000000.png")).string(), m);
      render::save_image((scene / "mask_visib" / (std::string(name) + "_000000.png")).string(), m);
      const render::PixelBox b = mask.bbox;
      gt.bbox_obj[0] = gt.bbox_visib[0] = b.x0;
      gt.bbox_obj[1] = gt.bbox_visib[1] = b.y0;
      gt.bbox_obj[2] = gt.bbox_visib[2] = b.width();
      gt.bbox_obj[3] = gt.bbox_visib[3] = b.height();
      gt.px_count_all = gt.px_count_visib = static_cast<int>(mask.count());
      f.gts.push_back(gt);
      frames.push_back(f);
    }
    data::write_bop_scene(scene.string(), frames);
  }
  return d;
}

// Writes a KPN (input 64, width 1/32) whose every cell proposes the dataset's box as seen
// at 0.4 m, shifted to the cell: its keypoint channels have zero weights and biases that
// encode that shape. Random weights alone propose degenerate keypoints that EPnP rejects,
// and a KPN trained for a test's few seconds is no better.
inline void write_box_kpn(const std::string& path, const TinyDataset& d) {
  nn::models::KpnConfig kc;
  kc.input_size = 64, kc.width = 1.0 / 32, kc.classes = 1;
  nn::models::KeypointProposalNet kpn(kc);
  kpn.init(3);
  pose::Pose p;
  p.t = Eigen::Vector3d(0, 0, 0.4);
  p.R = pose::so3_exp(Eigen::Vector3d(0.4, 0.3, 0.1));
  const Eigen::Matrix2Xd uv = pose::project(d.K, p, pose::compute_model_info(d.mesh).keypoints);
  for (auto& t : kpn.collect()) {
    for (int layer : {81, 93, 105}) {
      const std::string prefix = "layers." + std::to_string(layer) + ".conv.";
      if (t.name != prefix + "weight" && t.name != prefix + "bias") continue;
      const int64_t G = 64 / (layer == 81 ? 32 : layer == 93 ? 16 : 8);
      const double cell = 64.0 / static_cast<double>(G);
      const int64_t per_channel = t.value->numel() / t.value->dim(0);
      for (int64_t c = 0; c < 18; ++c) {
        if (t.name == prefix + "weight") {
          for (int64_t i = 0; i < per_channel; ++i) (*t.value)[c * per_channel + i] = 0;
        } else {
          const int64_t k = c / 2, axis = c % 2;
          (*t.value)[c] = k == 0 ? 0.f  // sigmoid(0) = 0.5: the cell's centre
                                 : static_cast<float>((uv(axis, k) - uv(axis, 0)) / cell + 0.5);
        }
      }
    }
  }
  nn::models::save_network(path, kpn);
}

}  // namespace cullnet::test
