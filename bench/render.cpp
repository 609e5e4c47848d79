// Rendering benchmarks at LINEMOD scale (640 x 480, LINEMOD's intrinsics, object at
// 0.6 m): mask rasterisation of a 20k-triangle mesh (a subdivided sphere 10 cm across;
// glmark2's bunny, 70k triangles, when installed), CullNet patch extraction for k = 6
// proposals, and a shaded two-object render per image.
#include <benchmark/benchmark.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <random>
#include <vector>

#include "nn/tensor.h"
#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/mask_rasterizer.h"
#include "render/patch.h"
#include "render/primitives.h"
#include "render/renderer.h"

namespace {

using namespace cullnet;

const char* const kBunnyPath = "/usr/share/glmark2/models/bunny.obj";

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

void BM_MaskRasterize(benchmark::State& state, const pose::Mesh& mesh, render::RasterMethod method,
                      bool cull) {
  render::MaskRasterizer r(0.01, method);
  r.set_cull_back_faces(cull);
  render::Mask mask;
  const pose::Intrinsics K = linemod_camera();
  int i = 0;
  for (auto _ : state) {
    r.rasterize(mesh, K, object_pose(0.01 * (i++ % 100)), render::PixelBox::of_size(640, 480),
                mask);
    benchmark::DoNotOptimize(mask.data.data());
  }
  state.counters["triangles"] = static_cast<double>(mesh.triangles.cols());
  r.rasterize(mesh, K, object_pose(0), render::PixelBox::of_size(640, 480), mask);
  state.counters["pixels"] = static_cast<double>(mask.count());  // at one fixed pose
}

BENCHMARK_CAPTURE(BM_MaskRasterize, sphere20k_scanline, sphere20k(),
                  render::RasterMethod::kScanline, false)
    ->Unit(benchmark::kMicrosecond);
BENCHMARK_CAPTURE(BM_MaskRasterize, sphere20k_scanline_cull, sphere20k(),
                  render::RasterMethod::kScanline, true)
    ->Unit(benchmark::kMicrosecond);
BENCHMARK_CAPTURE(BM_MaskRasterize, sphere20k_reference, sphere20k(),
                  render::RasterMethod::kReference, false)
    ->Unit(benchmark::kMicrosecond);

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

// A vertex-coloured 20k-triangle object and a box occluder over a 640 x 480 background.
void BM_ShadedRender(benchmark::State& state) {
  const render::Image bg = noise_image(640, 480);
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
    r.render(bg, linemod_camera(), objs, light, out);
    benchmark::DoNotOptimize(out.rgb.data.data());
  }
}
BENCHMARK(BM_ShadedRender)->Unit(benchmark::kMicrosecond);

}  // namespace

int main(int argc, char** argv) {
  pose::Mesh bunny;
  if (std::filesystem::exists(kBunnyPath)) {
    bunny = pose::load_mesh(kBunnyPath, 0.075);  // about 15 cm across
    for (auto [name, cull] : {std::pair{"bunny_scanline", false}, {"bunny_scanline_cull", true}})
      benchmark::RegisterBenchmark((std::string("BM_MaskRasterize/") + name).c_str(),
                                   [&bunny, cull = cull](benchmark::State& s) {
                                     BM_MaskRasterize(s, bunny, render::RasterMethod::kScanline,
                                                      cull);
                                   })
          ->Unit(benchmark::kMicrosecond);
  }
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
