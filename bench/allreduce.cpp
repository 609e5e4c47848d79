// Gradient averaging (pipeline/distributed.h) over the parameter lists of our two
// networks: the KPN (Darknet-53 + YOLOv3 head) and CullNet (ResNet-50-GN) at the demo's
// width 0.25 and the paper's 1.0. Arms: bucketed (8 MiB buckets) with the watchdog's
// polling, bucketed with blocking waits, and the per-tensor reference.
// Run it under MPI (alone it measures the single-process path, i.e. nothing):
//   mpirun -np 2 --oversubscribe bench_allreduce
// Only rank 0 reports. Iteration counts are fixed: every rank must make the same calls.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <memory>

#include "nn/models/cullnet_resnet.h"
#include "nn/models/kpn.h"
#include "pipeline/distributed.h"

namespace {

using cullnet::pipeline::Communicator;
using cullnet::pipeline::CommunicatorOptions;

Communicator* g_comm = nullptr;

// The networks are built once per (kind, width); only their tensors are used.
struct Nets {
  std::unique_ptr<cullnet::nn::models::KeypointProposalNet> kpn[2];
  std::unique_ptr<cullnet::nn::models::CullNetResNet> cull[2];
  std::vector<cullnet::nn::NamedTensor> tensors(int net, int w) {
    static const double widths[2] = {0.25, 1.0};
    if (net == 0) {
      if (!kpn[w]) {
        cullnet::nn::models::KpnConfig c;
        c.width = widths[w];
        kpn[w] = std::make_unique<cullnet::nn::models::KeypointProposalNet>(c);
      }
      return kpn[w]->collect();
    }
    if (!cull[w]) {
      cullnet::nn::models::CullNetConfig c;
      c.width = widths[w];
      cull[w] = std::make_unique<cullnet::nn::models::CullNetResNet>(c);
    }
    return cull[w]->collect();
  }
};
Nets g_nets;

// Args: network (0 KPN, 1 CullNet), width (0: 0.25, 1: 1.0), arm (0 bucketed + watchdog,
// 1 bucketed + blocking wait, 2 per-tensor reference).
void BM_AverageGradients(benchmark::State& state) {
  const auto tensors =
      g_nets.tensors(static_cast<int>(state.range(0)), static_cast<int>(state.range(1)));
  for (const auto& t : tensors)
    if (t.param) t.param->grad.fill(1e-3f);
  CommunicatorOptions o;
  o.timeout_s = state.range(2) == 1 ? 0 : 300;
  o.bucketed = state.range(2) != 2;
  g_comm->set_options(o);
  g_comm->barrier();
  for (auto _ : state) g_comm->average_gradients(tensors);
  const auto& r = g_comm->last_reduce();
  state.counters["MB"] = static_cast<double>(r.bytes) / (1 << 20);
  state.counters["messages"] = static_cast<double>(r.messages);
  state.counters["GB/s"] = benchmark::Counter(static_cast<double>(r.bytes) * 1e-9,
                                              benchmark::Counter::kIsIterationInvariantRate);
  state.counters["ranks"] = g_comm->size();
  state.SetLabel(std::string(state.range(0) == 0 ? "KPN" : "CullNet") + " width " +
                 (state.range(1) == 0 ? "0.25" : "1.0") + ", " +
                 (state.range(2) == 0   ? "bucketed"
                  : state.range(2) == 1 ? "bucketed, blocking wait"
                                        : "per-tensor reference"));
}
BENCHMARK(BM_AverageGradients)
    ->ArgsProduct({{0, 1}, {0, 1}, {0, 1, 2}})
    ->Iterations(10)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// Bucket size sweep (MiB) on the full-width KPN, watchdog polling.
void BM_BucketSize(benchmark::State& state) {
  const auto tensors = g_nets.tensors(0, 1);
  for (const auto& t : tensors)
    if (t.param) t.param->grad.fill(1e-3f);
  CommunicatorOptions o;
  o.bucket_bytes = state.range(0) << 20;
  g_comm->set_options(o);
  g_comm->barrier();
  for (auto _ : state) g_comm->average_gradients(tensors);
  const auto& r = g_comm->last_reduce();
  state.counters["messages"] = static_cast<double>(r.messages);
  state.counters["GB/s"] = benchmark::Counter(static_cast<double>(r.bytes) * 1e-9,
                                              benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_BucketSize)
    ->Arg(1)
    ->Arg(4)
    ->Arg(16)
    ->Arg(64)
    ->Arg(256)
    ->Iterations(5)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// Prints nothing (ranks other than 0).
class QuietReporter : public benchmark::BenchmarkReporter {
 public:
  bool ReportContext(const Context&) override { return true; }
  void ReportRuns(const std::vector<Run>&) override {}
};

}  // namespace

int main(int argc, char** argv) {
  Communicator comm;
  g_comm = &comm;
  benchmark::Initialize(&argc, argv);
  if (comm.is_root()) {
    std::printf("bench_allreduce: %s\n", comm.description().c_str());
    benchmark::RunSpecifiedBenchmarks();
  } else {
    QuietReporter quiet;
    benchmark::RunSpecifiedBenchmarks(&quiet);
  }
  benchmark::Shutdown();
  return 0;
}
