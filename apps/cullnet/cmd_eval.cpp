// `cullnet eval`: accuracy of KPN argmax, CullNet and RANSAC selection on a BOP split
// (pipeline/evaluate.h).
#include <cstdio>
#include <memory>

#include "commands.h"
#include "detection_args.h"
#include "pipeline/evaluate.h"
#include "zoom_args.h"

namespace cullnet::app {

namespace {

struct EvalArgs {
  pipeline::EvalOptions o;
  std::vector<int> objects;
  std::vector<std::string> culls;
  bool all_objects = false;
};

void run(EvalArgs& a) {
  if (a.all_objects || a.objects.size() > 1) {
    if (a.all_objects && !a.objects.empty())
      throw std::invalid_argument("eval: --all-objects and --object exclude each other");
    const auto m = pipeline::evaluate_objects(a.o, a.objects, a.culls);
    std::printf("eval: %zu objects; per-object table in %s/metrics.md, reports in %s/obj_<id>/\n",
                m["objects"].size(), a.o.out_dir.c_str(), a.o.out_dir.c_str());
    return;
  }
  if (a.culls.size() > 1)
    throw std::invalid_argument("eval: --cull given " + std::to_string(a.culls.size()) +
                                " times for one object");
  a.o.object_id = a.objects.empty() ? 0 : a.objects[0];
  a.o.cullnet = a.culls.empty() ? std::string() : a.culls[0];
  const auto m = pipeline::evaluate(a.o);
  std::printf(
      "eval: %d images of object %d (%d without it, for detection); report in %s "
      "(metrics.md, metrics.json, *.svg)\n",
      m["images"].get<int>(), m["object"].get<int>(), m["data"]["images_without_object"].get<int>(),
      a.o.out_dir.c_str());
}

}  // namespace

void add_eval_command(CLI::App& app) {
  auto a = std::make_shared<EvalArgs>();
  pipeline::EvalOptions& o = a->o;
  CLI::App* cmd = app.add_subcommand(
      "eval",
      "Evaluate pose accuracy on a BOP split: KPN argmax, CullNet and RANSAC over the top k, "
      "and detection (found where the object is, not found where it is not). Several "
      "objects: repeat --object (or --all-objects), with --cull once or per object");
  cmd->add_option("--data", o.dataset, "BOP dataset root folder")->required();
  cmd->add_option("--split", o.split, "Split to evaluate")->capture_default_str();
  cmd->add_option("--kpn", o.kpn, "KPN weights")->required();
  cmd->add_option("--cull", a->culls,
                  "CullNet weights (omit: no CullNet rows); once, or once per --object");
  cmd->add_option("--object", a->objects,
                  "BOP obj_id (default: the first object); repeat for a per-object report")
      ->check(CLI::Range(1, 999999));
  cmd->add_flag("--all-objects", a->all_objects, "Evaluate every object of the dataset");
  add_detection_options(cmd, o.detect_by, o.min_confidence,
                        "Detection threshold on the --detect-by score (infer's --min-confidence)");
  cmd->add_option("--bias", o.bias_file, "Bias-correction file (adds corrected rows)");
  cmd->add_option("--k", o.ks, "Values of k (a,b,..)")->delimiter(',')->capture_default_str();
  cmd->add_option("--out", o.out_dir, "Report folder")->required();
  cmd->add_option("--ransac-iterations", o.ransac.iterations, "RANSAC iterations")
      ->capture_default_str();
  cmd->add_option("--ransac-threshold", o.ransac.inlier_threshold, "RANSAC inlier threshold (px)")
      ->capture_default_str();
  cmd->add_option("--learning-curves", o.learning_curves, "Training logs to plot (a,b)")
      ->delimiter(',');
  cmd->add_option("--max-images", o.max_images,
                  "Evaluate at most this many images with the object (and as many without)");
  cmd->add_option("--overlays", o.overlays, "Overlay images to write")->capture_default_str();
  add_zoom_options(cmd, o.zoom);
  cmd->add_flag("!--no-progress", o.progress, "No progress bar");
  cmd->callback([a]() { run(*a); });
}

}  // namespace cullnet::app
