// `cullnet infer`: pose of one or several objects in images, as JSON (pipeline/infer.h).
#include <cstdio>
#include <memory>

#include "commands.h"
#include "detection_args.h"
#include "pipeline/infer.h"
#include "zoom_args.h"

namespace cullnet::app {
namespace {

struct InferArgs {
  pipeline::InferOptions o;
  std::vector<std::string> meshes, culls, biases;
  std::vector<double> mesh_scales;
  std::vector<int> obj_ids;
};

// A per-object option: given once for every object, or once per --mesh.
template <class T>
T per_object(const std::vector<T>& v, size_t i, const T& fallback) {
  return v.empty() ? fallback : v.size() == 1 ? v[0] : v[i];
}

template <class T>
void check_count(const std::vector<T>& v, size_t meshes, const char* name, bool once_ok) {
  if (v.empty() || v.size() == meshes || (once_ok && v.size() == 1)) return;
  throw std::invalid_argument(std::string("infer: ") + name + " given " + std::to_string(v.size()) +
                              " times for " + std::to_string(meshes) + " --mesh; give it " +
                              (once_ok ? "once or " : "") + "once per --mesh, in the same order");
}

void run(InferArgs& a) {
  const size_t n = a.meshes.size();
  check_count(a.mesh_scales, n, "--mesh-scale", true);
  check_count(a.culls, n, "--cull", true);
  check_count(a.biases, n, "--bias", n == 1);
  check_count(a.obj_ids, n, "--obj-id/--object", false);
  if (a.o.use_cullnet && a.culls.empty())
    throw std::invalid_argument("infer: --cull WEIGHTS is required unless --no-cull is given");
  a.o.objects.clear();
  for (size_t i = 0; i < n; ++i) {
    pipeline::ObjectModel io;
    io.mesh_path = a.meshes[i];
    io.mesh_scale = per_object(a.mesh_scales, i, 1.0);
    if (a.o.use_cullnet) io.cullnet_weights = per_object(a.culls, i, std::string());
    io.bias_file = a.biases.empty() ? std::string() : a.biases[a.biases.size() == 1 ? 0 : i];
    io.obj_id = a.obj_ids.empty() ? 0 : a.obj_ids[i];
    a.o.objects.push_back(io);
  }
  std::printf("%s\n", pipeline::run_infer(a.o).dump(2).c_str());
}

}  // namespace

void add_infer_command(CLI::App& app) {
  auto a = std::make_shared<InferArgs>();
  pipeline::InferOptions& o = a->o;
  CLI::App* cmd = app.add_subcommand(
      "infer",
      "Estimate the pose of one or several objects in images (no labels). Several objects: "
      "repeat --mesh (with --obj-id, and --cull, --mesh-scale, --bias once or per mesh, in the "
      "same order); one KPN forward per image serves them all, and each is reported found or "
      "not found by its confidence against --min-confidence");
  cmd->add_option("--kpn", o.kpn, "KPN weights (train-kpn's kpn.cnt)")->required();
  cmd->add_option("--cull", a->culls,
                  "CullNet weights (train-cull's cullnet.cnt); once, or once per --mesh");
  cmd->add_option("--mesh", a->meshes, "Object mesh (PLY/OBJ/3DS); repeat for several objects")
      ->required();
  cmd->add_option("--mesh-scale", a->mesh_scales,
                  "Factor from mesh units to metres (BOP: 0.001; default 1); once or per --mesh")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--obj-id,--object", a->obj_ids,
                  "Each mesh's BOP object id, once per --mesh (default: the ids the KPN file "
                  "records for its classes in order, else 1, 2, ...); picks the KPN class and "
                  "labels --csv. --object is the same option (eval's name for it)")
      ->check(CLI::Range(1, 999999));
  cmd->add_option("--camera", o.camera, "Intrinsics fx,fy,cx,cy (pixels)")->required();
  cmd->add_option("--k", o.k, "Proposals scored per object")->capture_default_str();
  cmd->add_flag("!--no-cull", o.use_cullnet, "Pick the KPN's most confident proposal");
  add_detection_options(
      cmd, o.detect_by, o.min_confidence,
      "Report an object as not found when its --detect-by score is below this "
      "(0: always report a pose; default measured, docs/accuracy.md, \"Not found\")");
  add_zoom_options(cmd, o.zoom);
  cmd->add_option("--bias", a->biases, "Bias-correction file (cullnet bias); once per --mesh");
  cmd->add_option("--overlay", o.overlay_dir, "Write overlay images into this folder");
  cmd->add_option("--out", o.out_dir, "Write <image stem>.json per image into this folder");
  cmd->add_option("--csv", o.csv,
                  "Write every pose made (found or not, with its score) into this file in the BOP "
                  "challenge's results format "
                  "(ids from <scene>/rgb/<image>.png, else scene 0 and the image's index)");
  cmd->add_option("images", o.images, "Images")->required();
  cmd->callback([a]() { run(*a); });
}

}  // namespace cullnet::app
