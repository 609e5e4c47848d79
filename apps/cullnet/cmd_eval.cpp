// `cullnet eval`: accuracy of KPN argmax, CullNet and RANSAC selection on a BOP split
// (pipeline/evaluate.h).
#include <cstdio>
#include <memory>

#include "commands.h"
#include "pipeline/evaluate.h"

namespace cullnet::app {

void add_eval_command(CLI::App& app) {
  auto o = std::make_shared<pipeline::EvalOptions>();
  CLI::App* cmd = app.add_subcommand("eval", "Evaluate pose accuracy on a BOP split");
  cmd->add_option("--data", o->dataset, "BOP dataset root folder")->required();
  cmd->add_option("--split", o->split, "Split to evaluate")->capture_default_str();
  cmd->add_option("--kpn", o->kpn, "KPN weights")->required();
  cmd->add_option("--cull", o->cullnet, "CullNet weights (omit: no CullNet rows)");
  cmd->add_option("--object", o->object_id, "BOP obj_id (0: the first object)");
  cmd->add_option("--bias", o->bias_file, "Bias-correction file (adds corrected rows)");
  cmd->add_option("--k", o->ks, "Values of k (a,b,..)")->delimiter(',')->capture_default_str();
  cmd->add_option("--out", o->out_dir, "Report folder")->required();
  cmd->add_option("--ransac-iterations", o->ransac.iterations, "RANSAC iterations")
      ->capture_default_str();
  cmd->add_option("--ransac-threshold", o->ransac.inlier_threshold, "RANSAC inlier threshold (px)")
      ->capture_default_str();
  cmd->add_option("--learning-curves", o->learning_curves, "Training logs to plot (a,b)")
      ->delimiter(',');
  cmd->add_option("--max-images", o->max_images, "Evaluate at most this many images");
  cmd->add_option("--overlays", o->overlays, "Overlay images to write")->capture_default_str();
  cmd->add_flag("!--no-progress", o->progress, "No progress bar");
  cmd->callback([o]() {
    const auto m = pipeline::evaluate(*o);
    std::printf(
        "eval: %d images of object %d (%d without it skipped); report in %s "
        "(metrics.md, metrics.json, *.svg)\n",
        m["images"].get<int>(), m["object"].get<int>(),
        m["data"]["images_without_object"].get<int>(), o->out_dir.c_str());
  });
}

}  // namespace cullnet::app
