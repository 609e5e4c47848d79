// EPnP on 9 points (with and without LM refinement) and the metrics on a 20k-vertex mesh.
#include <benchmark/benchmark.h>

#include <cmath>
#include <random>

#include "pose/epnp.h"
#include "pose/metrics.h"
#include "pose/model_info.h"
#include "pose/rotation.h"

namespace {

using namespace cullnet::pose;

const Intrinsics kK{572.4114, 573.5704, 325.2611, 242.0489};

struct Scene {
  Eigen::Matrix3Xd Xw;
  Eigen::Matrix2Xd u;
};

Scene nine_points(double noise_px) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> box(-0.1, 0.1);
  std::normal_distribution<double> n01;
  Scene s;
  s.Xw.resize(3, 9);
  for (int i = 0; i < 9; ++i) s.Xw.col(i) << box(rng), box(rng), box(rng);
  Pose p;
  p.R = random_rotation(rng);
  p.t << 0.02, -0.03, 0.8;
  s.u = project(kK, p, s.Xw);
  for (int i = 0; i < 9; ++i) s.u.col(i) += noise_px * Eigen::Vector2d(n01(rng), n01(rng));
  return s;
}

void BM_EPnP9(benchmark::State& state) {
  const Scene s = nine_points(1.0);
  EPnPOptions o;
  o.refine = state.range(0) != 0;
  for (auto _ : state) benchmark::DoNotOptimize(solve_epnp(kK, s.Xw, s.u, o));
  state.SetLabel(o.refine ? "EPnP + LM" : "EPnP");
}
BENCHMARK(BM_EPnP9)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

// ~20k vertices on a sphere of radius 5 cm (stacks x slices = 100 x 200).
Eigen::Matrix3Xd sphere_20k() {
  const int stacks = 100, slices = 200;
  Eigen::Matrix3Xd X(3, (stacks + 1) * slices);
  for (int a = 0; a <= stacks; ++a) {
    for (int b = 0; b < slices; ++b) {
      const double th = M_PI * a / stacks, ph = 2 * M_PI * b / slices;
      X.col(a * slices + b) << 0.05 * std::sin(th) * std::cos(ph),
          0.05 * std::sin(th) * std::sin(ph), 0.05 * std::cos(th);
    }
  }
  return X;
}

std::pair<Pose, Pose> two_poses() {
  Pose gt, est;
  gt.t << 0, 0, 0.8;
  est.R = so3_exp(Eigen::Vector3d(0.05, -0.02, 0.03));
  est.t << 0.004, -0.002, 0.81;
  return {est, gt};
}

void BM_ADD_20k(benchmark::State& state) {
  const Eigen::Matrix3Xd X = sphere_20k();
  const auto [est, gt] = two_poses();
  for (auto _ : state) benchmark::DoNotOptimize(add_error(X, est, gt));
  state.SetItemsProcessed(state.iterations() * X.cols());
}
BENCHMARK(BM_ADD_20k)->Unit(benchmark::kMicrosecond);

void BM_ADI_20k_KdTree(benchmark::State& state) {
  const Eigen::Matrix3Xd X = sphere_20k();
  const AdiMetric adi(X);  // built once per object
  const auto [est, gt] = two_poses();
  for (auto _ : state) benchmark::DoNotOptimize(adi(est, gt));
  state.SetItemsProcessed(state.iterations() * X.cols());
}
BENCHMARK(BM_ADI_20k_KdTree)->Unit(benchmark::kMillisecond);

void BM_ADI_20k_BuildTree(benchmark::State& state) {
  const Eigen::Matrix3Xd X = sphere_20k();
  for (auto _ : state) benchmark::DoNotOptimize(AdiMetric(X));
}
BENCHMARK(BM_ADI_20k_BuildTree)->Unit(benchmark::kMillisecond);

void BM_2D_20k(benchmark::State& state) {
  const Eigen::Matrix3Xd X = sphere_20k();
  const auto [est, gt] = two_poses();
  for (auto _ : state) benchmark::DoNotOptimize(reprojection_error_2d(kK, X, est, gt));
  state.SetItemsProcessed(state.iterations() * X.cols());
}
BENCHMARK(BM_2D_20k)->Unit(benchmark::kMicrosecond);

void BM_Diameter_20k(benchmark::State& state) {
  const Eigen::Matrix3Xd X = sphere_20k();  // worst case: every vertex on the bounding sphere
  for (auto _ : state) benchmark::DoNotOptimize(diameter(X));
}
BENCHMARK(BM_Diameter_20k)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
