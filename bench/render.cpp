// Rendering benchmarks at LINEMOD scale (640 x 480, f = 572): mask rasterisation of a
// 20k-triangle mesh (a subdivided sphere; glmark2's bunny when installed), CullNet patch
// extraction for k = 6 proposals, and a shaded render per image.
#include <benchmark/benchmark.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <random>
#include <vector>

#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/mask_rasterizer.h"
#include "render/primitives.h"

namespace {

using namespace cullnet;

pose::Intrinsics linemod_camera() {
  return {572.4114, 573.5704, 325.2611, 242.0490};
}

pose::Pose object_pose(double angle) {
  pose::Pose p;
  p.R = Eigen::AngleAxisd(angle, Eigen::Vector3d(0.3, 1, 0.2).normalized()).toRotationMatrix();
  p.t = {0.02, -0.01, 0.6};
  return p;
}

// A LINEMOD object (about 10 cm across at 0.6 m: some 100 pixels) with 20480 triangles.
const pose::Mesh& sphere20k() {
  static const pose::Mesh m = render::make_icosphere(0.05, 5);
  return m;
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
  state.counters["pixels"] = static_cast<double>(mask.count());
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

}  // namespace

BENCHMARK_MAIN();
