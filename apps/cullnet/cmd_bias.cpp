// `cullnet bias`: the z bias-correction offset from the training split (pipeline/evaluate.h).
#include <cstdio>
#include <memory>

#include "commands.h"
#include "pipeline/evaluate.h"
#include "zoom_args.h"

namespace cullnet::app {

void add_bias_command(CLI::App& app) {
  auto o = std::make_shared<pipeline::BiasOptions>();
  CLI::App* cmd = app.add_subcommand("bias", "Compute the z bias correction on a training split");
  cmd->add_option("--data", o->dataset, "BOP dataset root folder")->required();
  cmd->add_option("--split", o->split, "Split to fit on")->capture_default_str();
  cmd->add_option("--kpn", o->kpn, "KPN weights")->required();
  cmd->add_option("--cull", o->cullnet, "CullNet weights (omit: KPN argmax poses)");
  cmd->add_option("--object", o->object_id, "BOP obj_id (0: the first object)");
  cmd->add_option("--k", o->k, "Proposals per image")->capture_default_str();
  cmd->add_option("--bins", o->bins, "Histogram bins")->capture_default_str();
  cmd->add_option("--max-images", o->max_images, "Use at most this many images");
  cmd->add_option("--out", o->out, "Bias file to write (JSON)")->required();
  add_zoom_options(cmd, o->zoom);
  cmd->add_flag("--force", o->force,
                "Apply the fitted offset even when it does not lower the median |e_z| of the "
                "poses it was fitted on (by default such an offset is refused and 0 written)");
  auto no_progress = std::make_shared<bool>(false);
  cmd->add_flag("--no-progress", *no_progress, "No progress bar");
  cmd->callback([o, no_progress]() {
    o->progress = !*no_progress;
    const pose::BiasCorrection b = pipeline::compute_bias(*o);
    std::printf(
        "bias: z offset %.6f m written to %s (%s; median |e_z| %.4f -> %.4f m over %ld "
        "poses)\n",
        b.z_offset, o->out.c_str(), b.accepted ? "accepted" : "refused", b.median_abs_before,
        b.median_abs_after, b.samples);
  });
}

}  // namespace cullnet::app
