// Throughput of the tensor-file checksum, save and load, and of the losses and SGD step on
// the sizes training meets (KPN heads at 416x416 input, batch 8).
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "nn/io/crc32.h"
#include "nn/io/tensor_file.h"
#include "nn/loss/softmax_cross_entropy.h"
#include "nn/optim/sgd.h"

namespace cn = cullnet::nn;

namespace {

void fill_random(cn::Tensor& t, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> d(-1, 1);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = d(rng);
}

// Arg 0: fast (slicing-by-8), 1: bit-at-a-time reference.
void BM_Crc32(benchmark::State& state) {
  const bool reference = state.range(0) == 1;
  std::vector<uint8_t> bytes(size_t{16} << 20, 0x5A);
  for (auto _ : state)
    benchmark::DoNotOptimize(reference ? cn::crc32_update_reference(0, bytes.data(), bytes.size())
                                       : cn::crc32_update(0, bytes.data(), bytes.size()));
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * bytes.size()));
  state.SetLabel(reference ? "reference" : "fast");
}
BENCHMARK(BM_Crc32)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

std::string bench_path() {
  return (std::filesystem::temp_directory_path() /
          ("cullnet-bench-" + std::to_string(::getpid()) + ".cnt"))
      .string();
}

// A 64 MiB file in 8 tensors (a quarter of Darknet-53's weights).
cn::TensorFile bench_file() {
  cn::TensorFile f;
  f.metadata["arch"] = "bench";
  for (int i = 0; i < 8; ++i) {
    cn::Tensor t({512, 512, 3, 3});
    fill_random(t, i);
    f.tensors.emplace_back("layers." + std::to_string(i) + ".weight", std::move(t));
  }
  return f;
}

void BM_SaveTensorFile(benchmark::State& state) {
  const cn::TensorFile f = bench_file();
  const std::string path = bench_path();
  for (auto _ : state) cn::save_tensor_file(path, f);
  std::remove(path.c_str());
  state.SetBytesProcessed(state.iterations() * 8 * 512 * 512 * 9 * 4);
}
BENCHMARK(BM_SaveTensorFile)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_LoadTensorFile(benchmark::State& state) {
  const std::string path = bench_path();
  cn::save_tensor_file(path, bench_file());
  for (auto _ : state) benchmark::DoNotOptimize(cn::load_tensor_file(path));
  std::remove(path.c_str());
  state.SetBytesProcessed(state.iterations() * 8 * 512 * 512 * 9 * 4);
}
BENCHMARK(BM_LoadTensorFile)->Unit(benchmark::kMillisecond)->UseRealTime();

// Softmax cross-entropy over a KPN class map (8, C, 52, 52); arg 0: C, arg 1: 1 = reference.
void BM_SoftmaxCrossEntropy(benchmark::State& state) {
  const int64_t C = state.range(0);
  cn::softmax_cross_entropy_use_reference(state.range(1) == 1);
  cn::Tensor z({8, C, 52, 52}), dz;
  fill_random(z, 3);
  std::vector<int32_t> target(8 * 52 * 52);
  for (size_t i = 0; i < target.size(); ++i) target[i] = static_cast<int32_t>(i % C);
  for (auto _ : state)
    benchmark::DoNotOptimize(
        cn::softmax_cross_entropy(z, target, nullptr, cn::Normaliser::sum_of_weights(), dz));
  cn::softmax_cross_entropy_use_reference(false);
  state.SetItemsProcessed(state.iterations() * z.numel());
  state.SetLabel(state.range(1) == 1 ? "reference" : "fast");
}
BENCHMARK(BM_SoftmaxCrossEntropy)
    ->Args({13, 0})
    ->Args({13, 1})
    ->Args({80, 0})
    ->Args({80, 1})
    ->Unit(benchmark::kMicrosecond);

// One SGD step over 8M parameters (a 32 MiB weight tensor).
void BM_SgdStep(benchmark::State& state) {
  cn::Parameter p;
  p.init({2048, 4096}, true);
  fill_random(p.grad, 5);
  cn::SgdOptions o;
  o.schedule.lr0 = 1e-3;
  cn::Sgd sgd({{"w", &p.value, &p}}, o);
  sgd.step();  // first touch of the momentum buffer
  for (auto _ : state) sgd.step();
  state.SetItemsProcessed(state.iterations() * p.value.numel());
}
BENCHMARK(BM_SgdStep)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
