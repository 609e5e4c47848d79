// Synthetic training data: the object rendered by the shaded renderer (render/renderer.h)
// at random views (data/synth_view.h) over random backgrounds (data/background.h),
// written in the BOP layout so data/bop.h reads it back and real and synthetic data
// share one reader. Image i draws its view and background from Rng(mix(seed, i)) and its
// look (highlights, light colour, blur, noise, JPEG; data/synth_view.h) from a second
// stream of (seed, i): a seed gives byte-identical files.
#pragma once

#include <string>

#include "data/synth_view.h"
#include "pose/mesh.h"

namespace cullnet::data {

struct SynthSummary {
  int train = 0, test = 0;
  double seconds = 0;
};

// Renders opt.count images of `mesh` (metres, per-vertex colours or none) into `out_dir`:
// camera.json, models/models_info.json, models/obj_XXXXXX.ply (mm), and
// {train,test}/000001/{rgb,mask,mask_visib}/ + scene_camera/gt/gt_info.json.
SynthSummary synthesize(const pose::Mesh& mesh, const std::string& out_dir,
                        const SynthOptions& opt);

}  // namespace cullnet::data
