// End-to-end inference latency of PoseEstimator::estimate with random weights and its
// breakdown (KPN, decode, EPnP, masks, patches, CullNet), for the full-width networks of
// the paper (KPN at 416, k = 6 patches of 112 through ResNet-50-GN) and the small widths
// the demo trains. The object is a 20k-triangle sphere seen in a 640x480 image. Full and
// Demo run the paper's single KPN pass (no zoom pass, random weights record no share, and
// no shift views); DemoShiftViews adds the default four shift views
// (pipeline/shift_views.h), three more KPN forwards.
//   bench_pipeline --benchmark_filter=Full   (the figure)
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>

#include "data/bop_writer.h"
#include "nn/models/network_file.h"
#include "pipeline/pose_estimator.h"
#include "render/primitives.h"

namespace {

namespace fs = std::filesystem;

struct Setup {
  std::string dir, kpn, cull, mesh;
  Setup(double kpn_width, int input, double cull_width) {
    dir = (fs::temp_directory_path() / ("cullnet_bench_pipeline_" + std::to_string(getpid())))
              .string();
    fs::create_directories(dir);
    kpn = dir + "/kpn.cnt", cull = dir + "/cull.cnt", mesh = dir + "/sphere.ply";
    cullnet::nn::models::KpnConfig kc;
    kc.input_size = input, kc.width = kpn_width;
    cullnet::nn::models::KeypointProposalNet k(kc);
    k.init(1);
    cullnet::nn::models::save_network(kpn, k);
    cullnet::nn::models::CullNetConfig cc;
    cc.width = cull_width;
    cullnet::nn::models::CullNetResNet c(cc);
    c.init(2);
    cullnet::nn::models::save_network(cull, c);
    cullnet::data::write_ply(mesh, cullnet::render::make_icosphere(0.05, 5), 1.0);
  }
  ~Setup() { fs::remove_all(dir); }
};

void run(benchmark::State& state, double kpn_width, int input, double cull_width, int shift_views) {
  Setup s(kpn_width, input, cull_width);
  cullnet::pipeline::PoseEstimatorOptions o;
  o.zoom.fill = 0;
  o.zoom.shift_views = shift_views;
  cullnet::pipeline::PoseEstimator est(s.kpn, s.cull, s.mesh, o);
  cullnet::render::Image img(640, 480, 3);
  for (size_t i = 0; i < img.data.size(); ++i) img.data[i] = static_cast<uint8_t>(i * 31 % 253);
  const cullnet::pose::Intrinsics K{572.4, 573.6, 325.3, 242.0};
  cullnet::pipeline::EstimateTimings sum;
  int64_t n = 0;
  est.estimate(img, K);  // warm-up: buffers, packed weights
  for (auto _ : state) {
    const auto e = est.estimate(img, K);
    benchmark::DoNotOptimize(e.hypotheses.data());
    const auto& t = e.timings;
    sum.resize += t.resize, sum.kpn += t.kpn, sum.decode += t.decode, sum.epnp += t.epnp;
    sum.masks += t.masks, sum.patches += t.patches, sum.cullnet += t.cullnet, sum.total += t.total;
    ++n;
  }
  const double d = static_cast<double>(n);
  state.counters["resize_ms"] = sum.resize / d;
  state.counters["kpn_ms"] = sum.kpn / d;
  state.counters["decode_ms"] = sum.decode / d;
  state.counters["epnp_ms"] = sum.epnp / d;
  state.counters["masks_ms"] = sum.masks / d;
  state.counters["patches_ms"] = sum.patches / d;
  state.counters["cullnet_ms"] = sum.cullnet / d;
  state.counters["total_ms"] = sum.total / d;
}

void BM_Full(benchmark::State& state) {
  run(state, 1.0, 416, 1.0, 1);
}
void BM_Demo(benchmark::State& state) {
  run(state, 0.125, 160, 0.125, 1);  // scripts/demo.sh's networks
}
void BM_DemoShiftViews(benchmark::State& state) {
  run(state, 0.125, 160, 0.125, 4);
}

BENCHMARK(BM_Full)->Unit(benchmark::kMillisecond)->Iterations(3)->UseRealTime();
BENCHMARK(BM_Demo)->Unit(benchmark::kMillisecond)->Iterations(10)->UseRealTime();
BENCHMARK(BM_DemoShiftViews)->Unit(benchmark::kMillisecond)->Iterations(10)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
