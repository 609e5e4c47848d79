// Rendering benchmarks at LINEMOD scale (640 x 480, LINEMOD's intrinsics, object at
// 0.6 m): mask rasterisation of a 20k-triangle mesh (a subdivided sphere 10 cm across;
// glmark2's bunny, 70k triangles, when installed), CullNet patch extraction for k = 6
// proposals, and a shaded two-object render per image.
#include <benchmark/benchmark.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <random>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "nn/tensor.h"
#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/mask_rasterizer.h"
#include "render/patch.h"
#include "render/prepared_mesh.h"
#include "render/primitives.h"
#include "render/renderer.h"

namespace {

using namespace cullnet;

const char* const kModelDir = "/usr/share/glmark2/models";

pose::Intrinsics linemod_camera() {
  return {572.4114, 573.5704, 325.2611, 242.0490};
}

pose::Pose object_pose(double angle, double dx = 0) {
  pose::Pose p;
  p.R = Eigen::AngleAxisd(angle, Eigen::Vector3d(0.3, 1, 0.2).normalized()).toRotationMatrix();
  p.t = {0.02 + dx, -0.01, 0.6};
  return p;
}

const pose::Mesh& sphere20k() {
  static const pose::Mesh m = render::make_icosphere(0.05, 5);  // 20480 triangles
  return m;
}

render::Image noise_image(int w, int h) {
  std::mt19937 rng(1);
  render::Image img(w, h, 3);
  for (auto& v : img.data) v = static_cast<uint8_t>(rng() & 255);
  return img;
}

// cull: force back-face culling; auto_cull: kBatched's automatic culling of closed
// meshes; prepared: pass a PreparedMesh (else the pose::Mesh overload and its cache).
struct MaskCase {
  render::RasterMethod method = render::RasterMethod::kBatched;
  bool cull = false, auto_cull = true, prepared = false;
};

void BM_MaskRasterize(benchmark::State& state, const pose::Mesh& mesh, MaskCase c) {
  render::MaskRasterizer r(0.01, c.method);
  r.set_cull_back_faces(c.cull);
  r.set_auto_cull(c.auto_cull);
  const render::PreparedMesh prepared(mesh);
  render::Mask mask;
  const pose::Intrinsics K = linemod_camera();
  const render::PixelBox image = render::PixelBox::of_size(640, 480);
  auto draw = [&](const pose::Pose& pose) {
    if (c.prepared)
      r.rasterize(prepared, K, pose, image, mask);
    else
      r.rasterize(mesh, K, pose, image, mask);
  };
  int i = 0;
  for (auto _ : state) {
    draw(object_pose(0.01 * (i++ % 100)));
    benchmark::DoNotOptimize(mask.data.data());
  }
  state.counters["triangles"] = static_cast<double>(mesh.triangles.cols());
  state.counters["closed"] = prepared.closed();
  draw(object_pose(0));
  state.counters["pixels"] = static_cast<double>(mask.count());  // at one fixed pose
  state.counters["culled"] = r.last_culled();
}

void register_mask_benchmarks(const std::string& name, const pose::Mesh& mesh) {
  using render::RasterMethod;
  const std::pair<const char*, MaskCase> cases[] = {
      {"batched", {RasterMethod::kBatched, false, true, false}},
      {"batched_prepared", {RasterMethod::kBatched, false, true, true}},
      {"batched_no_auto_cull", {RasterMethod::kBatched, false, false, true}},
      {"scanline", {RasterMethod::kScanline, false, false, false}},
      {"scanline_cull", {RasterMethod::kScanline, true, false, false}},
      {"reference", {RasterMethod::kReference, false, false, false}},
  };
  for (const auto& [label, c] : cases)
    benchmark::RegisterBenchmark(
        ("BM_MaskRasterize/" + name + "_" + label).c_str(),
        [&mesh, c = c](benchmark::State& s) { BM_MaskRasterize(s, mesh, c); })
        ->Unit(benchmark::kMicrosecond);
}

// k = 6 proposals around one pose, as CullNet scores them: (6, 4, 112, 112).
void BM_PatchExtract(benchmark::State& state) {
  const render::Image img = noise_image(640, 480);
  render::PatchExtractor ex;
  std::vector<pose::Pose> poses;
  for (int n = 0; n < 6; ++n) poses.push_back(object_pose(0.05 * n, 0.003 * n));
  nn::Tensor batch;
  std::vector<render::PatchInfo> info;
  for (auto _ : state) {
    ex.extract(img, sphere20k(), linemod_camera(), poses, batch, info);
    benchmark::DoNotOptimize(batch.data());
  }
}
BENCHMARK(BM_PatchExtract)->Unit(benchmark::kMicrosecond);

// A vertex-coloured 20k-triangle object and a box occluder over a background of
// state.range(0) x state.range(1) pixels (LINEMOD's camera scaled with the image).
void BM_ShadedRender(benchmark::State& state) {
  const int w = static_cast<int>(state.range(0)), h = static_cast<int>(state.range(1));
  const double scale = w / 640.0;
  const pose::Intrinsics K0 = linemod_camera();
  const pose::Intrinsics K{K0.fx * scale, K0.fy * scale, K0.cx * scale, K0.cy * scale};
  const render::Image bg = noise_image(w, h);
  pose::Mesh sphere = sphere20k();
  sphere.colors = (sphere.vertices.cast<float>().array() / 0.1f + 0.5f).matrix();
  const pose::Mesh box = render::make_box({-0.03, -0.03, -0.03}, {0.03, 0.03, 0.03});
  std::vector<render::RenderObject> objs(2);
  objs[0].mesh = &sphere;
  objs[0].pose = object_pose(0.3);
  objs[0].material.use_vertex_colors = true;
  objs[1].mesh = &box;
  objs[1].pose = object_pose(0.7, 0.05);
  objs[1].pose.t.z() = 0.5;
  render::Light light;
  light.direction = {0.4, -0.6, -1};
  render::Renderer r;
  render::RenderResult out;
  for (auto _ : state) {
    r.render(bg, K, objs, light, out);
    benchmark::DoNotOptimize(out.rgb.data.data());
  }
}
BENCHMARK(BM_ShadedRender)->Args({640, 480})->Args({320, 240})->Unit(benchmark::kMicrosecond);

}  // namespace

int main(int argc, char** argv) {
  register_mask_benchmarks("sphere20k", sphere20k());
  // glmark2's meshes when installed, about 15 cm across (cullnet synth's scales).
  std::vector<std::pair<std::string, pose::Mesh>> meshes;
  for (const auto& [name, file, scale] :
       {std::tuple{"bunny", "bunny.obj", 0.075}, {"horse", "horse.3ds", 0.08}}) {
    const std::string path = std::string(kModelDir) + "/" + file;
    if (std::filesystem::exists(path)) meshes.emplace_back(name, pose::load_mesh(path, scale));
  }
  for (const auto& [name, mesh] : meshes) register_mask_benchmarks(name, mesh);
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
