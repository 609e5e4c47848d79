// Reader for the BOP dataset layout (Hodan et al., bop.felk.cvut.cz), in which LINEMOD,
// Occlusion LINEMOD and the project's own synthetic data (data/synth.h) are stored:
//
//   <root>/camera.json                      fx fy cx cy width height (optional)
//   <root>/models/models_info.json          per object: diameter, min_x.., size_x.. (mm),
//                                           symmetries_discrete / symmetries_continuous
//   <root>/models/obj_XXXXXX.ply            meshes in millimetres
//   <root>/<split>/<scene>/scene_camera.json   per image: cam_K (row-major 9)
//   <root>/<split>/<scene>/scene_gt.json       per image: [{cam_R_m2c (row-major 9),
//                                                           cam_t_m2c (mm), obj_id}]
//   <root>/<split>/<scene>/scene_gt_info.json  per image and instance: visib_fract (optional)
//   <root>/<split>/<scene>/rgb/XXXXXX.png|jpg
//   <root>/<split>/<scene>/mask/XXXXXX_YYYYYY.png, mask_visib/XXXXXX_YYYYYY.png (optional)
//
// Scenes are the numeric folders of <split>, in increasing order; images in increasing
// id. Translations and model extents are converted from mm to metres.
#pragma once

#include <string>

#include "data/dataset.h"

namespace cullnet::data {

// Reads models/models_info.json (and finds each obj_XXXXXX.ply). Throws DataError.
std::map<int, ObjectInfo> read_bop_models(const std::string& root);

// Reads every scene of one split ("train", "test", "train_pbr", ...). Throws DataError
// naming the file and the problem; with options.skip_bad, bad images (and scenes whose
// JSON files are missing or unparsable) are skipped and listed in Dataset::skipped.
Dataset read_bop(const std::string& root, const std::string& split,
                 const ReadOptions& options = {});

// The path of models/obj_XXXXXX.ply for an object id.
std::string bop_model_path(const std::string& root, int obj_id);

}  // namespace cullnet::data
