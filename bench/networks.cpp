// The two networks on random weights (width 1.0 unless named): forward (inference mode) and one
// training step (train-mode forward + backward of L = sum(r * y); no optimiser update, no
// dL/d(image): the first conv skips backward-data, as in training and in PyTorch),
// at the shapes the pipeline runs them:
//   kpn_forward          (1, 3, 416, 416)
//   cullnet_forward/6    (6, 4, 112, 112)   six pose hypotheses (and /1: one patch)
//   kpn_train_step       (1, 3, 416, 416)
//   cullnet_train_step   (8, 4, 112, 112)
// and, at the widths trained on the 2-core machine, the whole training step (train-mode
// forward + backward + the optimiser's update, each trainer's default: Adam for KPN, SGD for
// CullNet) on random data, no loader, no loss (r as above):
//   kpn_train_update/w_milli:125/s:160/b:8/r:R      (8, 3, 160, 160), width 0.125
//   kpn_train_update/w_milli:250/s:320/b:8/r:R      (8, 3, 320, 320), width 0.25
//   cullnet_train_update/w_milli:125/s:112/b:32/r:R (32, 4, 112, 112), width 0.125
// with images/s (patches/s for CullNet) as a counter; r:1 one network on all threads,
// r:2 two replicas of b/2 images, one thread each (pipeline/replicas.h).
// Counters: GFLOP/s (forward convs + fc, 2 x MACs; a train step counts 3x the forward),
// peak_rss_MiB (VmHWM of /proc/self/status: the process's high-water mark so far, so run
// one benchmark alone, --benchmark_filter=..., to see its own peak), faults_per_iter (minor
// page faults per timed iteration, after the warm-up: 0 when every buffer is reused).
// Every layer's kernel switch applies: CULLNET_CONV_ALGO=reference|im2col|winograd|auto.
// CPU is the process's CPU time (all threads): on a loaded machine compare it at
// OMP_NUM_THREADS=1 with bench/torch_networks.py --threads 1.
#include <benchmark/benchmark.h>
#include <sys/resource.h>

#include <array>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "nn/models/cullnet_resnet.h"
#include "nn/models/kpn.h"
#include "nn/optim/sgd.h"
#include "pipeline/replicas.h"

namespace {

using namespace cullnet::nn;
using namespace cullnet::nn::models;

double peak_rss_mib() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;  // kB
  return 0;
}

void fill(Tensor& t, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = u(rng);
}

// Calls before the timed loop: the first touches every buffer; the second is needed too,
// because glibc's malloc raises its mmap threshold only when the first large block is
// freed, so Eigen's per-product packing buffers still come fresh from the kernel (and
// fault) in the second call (measured on kpn_train_step: about 500 faults each in the
// second forward and backward, none from the third on).
constexpr int kWarmUpSteps = 2;

long minor_faults() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_minflt;
}

// faults0: minor_faults() before the timed loop.
void report(benchmark::State& state, double flops_per_iteration, long faults0) {
  state.counters["faults_per_iter"] =
      static_cast<double>(minor_faults() - faults0) / static_cast<double>(state.iterations());
  state.counters["GFLOP/s"] =
      benchmark::Counter(flops_per_iteration * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["peak_rss_MiB"] = peak_rss_mib();
}

void kpn_forward(benchmark::State& state) {
  KeypointProposalNet net(KpnConfig{});
  net.init(1);
  net.set_training(false);
  Tensor x({1, 3, 416, 416});
  fill(x, 2);
  for (int i = 0; i < kWarmUpSteps; ++i) net.forward(x);  // warm-up
  const long faults0 = minor_faults();
  for (auto _ : state) benchmark::DoNotOptimize(net.forward(x)[2]->data());
  report(state, net.flops(1), faults0);
}

void kpn_train_step(benchmark::State& state) {
  KeypointProposalNet net(KpnConfig{});
  net.init(1);
  net.set_input_gradient(false);  // as training does, and PyTorch for an image input
  Tensor x({1, 3, 416, 416});
  fill(x, 2);
  auto out = net.forward(x);
  std::array<Tensor, 3> r;
  for (int k = 0; k < 3; ++k) {
    r[k] = Tensor(out[k]->shape());
    fill(r[k], 10 + k);
  }
  const auto tensors = net.collect();
  net.backward(r[0], r[1], r[2]);
  for (int i = 1; i < kWarmUpSteps; ++i) {  // warm-up
    net.forward(x);
    net.backward(r[0], r[1], r[2]);
  }
  const long faults0 = minor_faults();
  for (auto _ : state) {
    zero_grad(tensors);
    net.forward(x);
    benchmark::DoNotOptimize(net.backward(r[0], r[1], r[2]).data());
  }
  report(state, 3 * net.flops(1), faults0);
}

void cullnet_forward(benchmark::State& state) {
  CullNetResNet net(CullNetConfig{});
  net.init(1);
  net.set_training(false);
  const int64_t batch = state.range(0);
  Tensor x({batch, 4, 112, 112});
  fill(x, 3);
  for (int i = 0; i < kWarmUpSteps; ++i) net.forward(x);  // warm-up
  const long faults0 = minor_faults();
  for (auto _ : state) benchmark::DoNotOptimize(net.forward(x).data());
  report(state, net.flops(batch), faults0);
}

void cullnet_train_step(benchmark::State& state) {
  CullNetResNet net(CullNetConfig{});
  net.init(1);
  net.set_input_gradient(false);  // as training does, and PyTorch for an image input
  Tensor x({8, 4, 112, 112});
  fill(x, 3);
  Tensor r({8, 1});
  fill(r, 4);
  const auto tensors = net.collect();
  for (int i = 0; i < kWarmUpSteps; ++i) {  // warm-up
    net.forward(x);
    net.backward(r);
  }
  const long faults0 = minor_faults();
  for (auto _ : state) {
    zero_grad(tensors);
    net.forward(x);
    benchmark::DoNotOptimize(net.backward(r).data());
  }
  report(state, 3 * net.flops(8), faults0);
}

// range(0): width in 1/1000, range(1): input size, range(2): batch.
double width_arg(const benchmark::State& state) {
  return static_cast<double>(state.range(0)) / 1000.0;
}

// Times step() (after the warm-up) and reports the counters above and images/s.
template <typename Step>
void time_steps(benchmark::State& state, const Step& step, double flops_per_step, int64_t batch) {
  for (int i = 0; i < kWarmUpSteps; ++i) step();
  const long faults0 = minor_faults();
  for (auto _ : state) step();
  report(state, flops_per_step, faults0);
  state.counters["images/s"] =
      benchmark::Counter(static_cast<double>(batch), benchmark::Counter::kIsIterationInvariantRate);
}

// r = 1: one network, its layers on all threads. r > 1: r replicas (pipeline/replicas.h),
// each running batch / r images on one thread, the gradients summed into the first.
void kpn_train_update(benchmark::State& state) {
  KpnConfig config;
  config.width = width_arg(state);
  config.input_size = state.range(1);
  const int64_t batch = state.range(2), replicas = state.range(3), micro = batch / replicas;
  std::vector<std::unique_ptr<KeypointProposalNet>> nets;
  std::vector<std::vector<NamedTensor>> lists;
  std::vector<Tensor> x;
  std::vector<std::array<Tensor, 3>> r(static_cast<size_t>(replicas));
  for (int64_t k = 0; k < replicas; ++k) {
    nets.push_back(std::make_unique<KeypointProposalNet>(config));
    nets.back()->init(1);
    nets.back()->set_input_gradient(false);
    lists.push_back(nets.back()->collect());
    x.emplace_back(Shape{micro, 3, config.input_size, config.input_size});
    fill(x.back(), static_cast<uint32_t>(2 + k));
    auto out = nets.back()->forward(x.back());
    for (int i = 0; i < 3; ++i) {
      r[k][i] = Tensor(out[i]->shape());
      fill(r[k][i], static_cast<uint32_t>(10 + 3 * k + i));
    }
  }
  SgdOptions so;
  so.algorithm = OptimiserAlgorithm::kAdam;  // train-kpn's default
  so.schedule.lr0 = 1e-6;                    // small: random data must not blow the weights up
  Sgd optimiser(lists[0], so);
  cullnet::pipeline::Replicas group(lists);
  auto step = [&]() {
    group.run(replicas, [&](int k, int64_t) {
      nets[k]->forward(x[k]);
      nets[k]->backward(r[k][0], r[k][1], r[k][2]);
    });
    optimiser.step();
  };
  time_steps(state, step, 3 * nets[0]->flops(batch), batch);
}

void cullnet_train_update(benchmark::State& state) {
  CullNetConfig config;
  config.width = width_arg(state);
  config.input_size = state.range(1);
  const int64_t batch = state.range(2), replicas = state.range(3), micro = batch / replicas;
  std::vector<std::unique_ptr<CullNetResNet>> nets;
  std::vector<std::vector<NamedTensor>> lists;
  std::vector<Tensor> x, r;
  for (int64_t k = 0; k < replicas; ++k) {
    nets.push_back(std::make_unique<CullNetResNet>(config));
    nets.back()->init(1);
    nets.back()->set_input_gradient(false);
    lists.push_back(nets.back()->collect());
    x.emplace_back(Shape{micro, 4, config.input_size, config.input_size});
    fill(x.back(), static_cast<uint32_t>(3 + k));
    r.emplace_back(Shape{micro, 1});
    fill(r.back(), static_cast<uint32_t>(40 + k));
  }
  SgdOptions so;  // SGD with momentum, train-cull's default
  so.schedule.lr0 = 1e-6;
  Sgd optimiser(lists[0], so);
  cullnet::pipeline::Replicas group(lists);
  auto step = [&]() {
    group.run(replicas, [&](int k, int64_t) {
      nets[k]->forward(x[k]);
      nets[k]->backward(r[k]);
    });
    optimiser.step();
  };
  time_steps(state, step, 3 * nets[0]->flops(batch), batch);
}

BENCHMARK(kpn_forward)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();
BENCHMARK(cullnet_forward)
    ->Arg(1)
    ->Arg(6)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();
BENCHMARK(kpn_train_step)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();
BENCHMARK(cullnet_train_step)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

BENCHMARK(kpn_train_update)
    ->ArgNames({"w_milli", "s", "b", "r"})
    ->Args({125, 160, 8, 1})
    ->Args({125, 160, 8, 2})
    ->Args({250, 320, 8, 1})
    ->Args({250, 320, 8, 2})
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();
BENCHMARK(cullnet_train_update)
    ->ArgNames({"w_milli", "s", "b", "r"})
    ->Args({125, 112, 32, 1})
    ->Args({125, 112, 32, 2})
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
