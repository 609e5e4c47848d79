// Writes the BOP layout that data/bop.h reads (used by the synthetic data generator):
// JSON files with the BOP keys, translations and extents in millimetres, meshes as
// ASCII PLY in millimetres with per-vertex colours. Files are written atomically
// (temporary file + rename) so an interrupted run never leaves half a JSON file.
#pragma once

#include <string>
#include <vector>

#include "data/dataset.h"
#include "pose/mesh.h"

namespace cullnet::data {

// One written image of a scene: its K and instances, plus the scene_gt_info numbers.
struct BopFrame {
  int image_id = 0;
  pose::Intrinsics K;
  struct Gt {
    int obj_id = 0;
    pose::Pose pose;         // metres
    int bbox_obj[4] = {};    // x, y, w, h of the full silhouette (pixels)
    int bbox_visib[4] = {};  // of the visible part
    int px_count_all = 0, px_count_visib = 0;
  };
  std::vector<Gt> gts;
};

void write_bop_camera(const std::string& root, const pose::Intrinsics& K, int width, int height);
// models/models_info.json for the given objects (metres in, mm written).
void write_bop_models_info(const std::string& root, const std::vector<ObjectInfo>& objects);
// Mesh (metres) as ASCII PLY with vertices multiplied by `scale` (1000: millimetres, as
// BOP's models/obj_XXXXXX.ply; 1: metres, as single-shot pose's LINEMOD .ply), with
// vertex colours when it has them.
void write_ply(const std::string& path, const pose::Mesh& mesh, double scale = 1000.0);
// scene_camera.json, scene_gt.json, scene_gt_info.json of one scene folder.
void write_bop_scene(const std::string& scene_dir, const std::vector<BopFrame>& frames);

// Writes `text` to `path` atomically; throws DataError naming the file on failure.
void write_text_file(const std::string& path, const std::string& text);

}  // namespace cullnet::data
