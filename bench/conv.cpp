// Convolution benchmarks over the real layer shapes of the two networks:
//   - Darknet-53 + YOLOv3 head (COCO head, 255 outputs) at 416x416, batch 1: 75 convs
//   - ResNet-50 with a 4-channel stem (CullNet) at 112x112, batch 8: 53 convs
// Each distinct shape once, with `count` = how often it occurs, for forward (inference
// mode, cached transforms), backward-data (training: Winograd transform included) and
// backward-weights, and the training forward (fwd_train: nothing kept between calls, so
// Winograd's weight transform and im2col's packing of W are included). Counters: GFLOPs = effective
// rate (direct-conv FLOPs / time, whatever algorithm ran), pct_peak = GFLOPs / the FMA peak
// measured in this same program with all threads (fma_peak/1 and fma_peak/0 = all threads report
// it). The label names the algorithm. The *_cpu counters use process CPU time per thread instead of
// wall time: on a shared machine that others load, they estimate the rate with a core per thread
// (spinning at OpenMP barriers counts as busy, so they are not flattering). darknet53_fpn_conv_sum
// runs all 75 convs of the network forward, as in one inference. CULLNET_GEMM=eigen_product runs
// Eigen's product expression (weights packed in every product, none kept in inference;
// nn/switches.h).
//
//   bench_conv --benchmark_format=json --benchmark_out=conv.json
//   python3 bench/torch_conv_compare.py conv.json     # PyTorch on the same shapes
#include <benchmark/benchmark.h>
#include <immintrin.h>
#include <omp.h>
#include <time.h>

#include <chrono>
#include <cstring>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "nn/kernels/conv_im2col.h"
#include "nn/kernels/winograd.h"
#include "nn/layers/conv2d.h"

namespace {

using cullnet::nn::Conv2d;
using cullnet::nn::ConvAlgorithm;
using cullnet::nn::ConvGeometry;
using cullnet::nn::Tensor;

struct ConvShape {
  const char* net;
  const char* name;
  int64_t N, Cin, H, W, Cout, k, stride, pad;
  int count;  // occurrences in the network
};

// Darknet-53 (52 convs) + YOLOv3 FPN head (23 convs) at 416, batch 1.
const ConvShape kDarknet[] = {
    {"darknet", "conv0_3x3_3to32_416", 1, 3, 416, 416, 32, 3, 1, 1, 1},
    {"darknet", "down1_3x3s2_32to64_416", 1, 32, 416, 416, 64, 3, 2, 1, 1},
    {"darknet", "res_1x1_64to32_208", 1, 64, 208, 208, 32, 1, 1, 0, 1},
    {"darknet", "res_3x3_32to64_208", 1, 32, 208, 208, 64, 3, 1, 1, 1},
    {"darknet", "down2_3x3s2_64to128_208", 1, 64, 208, 208, 128, 3, 2, 1, 1},
    {"darknet", "res_1x1_128to64_104", 1, 128, 104, 104, 64, 1, 1, 0, 2},
    {"darknet", "res_3x3_64to128_104", 1, 64, 104, 104, 128, 3, 1, 1, 2},
    {"darknet", "down3_3x3s2_128to256_104", 1, 128, 104, 104, 256, 3, 2, 1, 1},
    {"darknet", "1x1_256to128_52", 1, 256, 52, 52, 128, 1, 1, 0, 10},
    {"darknet", "3x3_128to256_52", 1, 128, 52, 52, 256, 3, 1, 1, 11},
    {"darknet", "down4_3x3s2_256to512_52", 1, 256, 52, 52, 512, 3, 2, 1, 1},
    {"darknet", "1x1_512to256_26", 1, 512, 26, 26, 256, 1, 1, 0, 10},
    {"darknet", "3x3_256to512_26", 1, 256, 26, 26, 512, 3, 1, 1, 11},
    {"darknet", "down5_3x3s2_512to1024_26", 1, 512, 26, 26, 1024, 3, 2, 1, 1},
    {"darknet", "1x1_1024to512_13", 1, 1024, 13, 13, 512, 1, 1, 0, 7},
    {"darknet", "3x3_512to1024_13", 1, 512, 13, 13, 1024, 3, 1, 1, 7},
    {"darknet", "head_1x1_1024to255_13", 1, 1024, 13, 13, 255, 1, 1, 0, 1},
    {"darknet", "head_1x1_512to256_13", 1, 512, 13, 13, 256, 1, 1, 0, 1},
    {"darknet", "head_1x1_768to256_26", 1, 768, 26, 26, 256, 1, 1, 0, 1},
    {"darknet", "head_1x1_512to255_26", 1, 512, 26, 26, 255, 1, 1, 0, 1},
    {"darknet", "head_1x1_256to128_26", 1, 256, 26, 26, 128, 1, 1, 0, 1},
    {"darknet", "head_1x1_384to128_52", 1, 384, 52, 52, 128, 1, 1, 0, 1},
    {"darknet", "head_1x1_256to255_52", 1, 256, 52, 52, 255, 1, 1, 0, 1},
};

// ResNet-50 (torchvision v1.5: stride in the 3x3) with a 4-channel stem at 112, batch 8.
const ConvShape kResNet[] = {
    {"resnet", "stem_7x7s2_4to64_112", 8, 4, 112, 112, 64, 7, 2, 3, 1},
    {"resnet", "l1_1x1_64to64_28", 8, 64, 28, 28, 64, 1, 1, 0, 1},
    {"resnet", "l1_3x3_64to64_28", 8, 64, 28, 28, 64, 3, 1, 1, 3},
    {"resnet", "l1_1x1_64to256_28", 8, 64, 28, 28, 256, 1, 1, 0, 4},
    {"resnet", "l1_1x1_256to64_28", 8, 256, 28, 28, 64, 1, 1, 0, 2},
    {"resnet", "l2_1x1_256to128_28", 8, 256, 28, 28, 128, 1, 1, 0, 1},
    {"resnet", "l2_3x3s2_128to128_28", 8, 128, 28, 28, 128, 3, 2, 1, 1},
    {"resnet", "l2_1x1_128to512_14", 8, 128, 14, 14, 512, 1, 1, 0, 4},
    {"resnet", "l2_ds_1x1s2_256to512_28", 8, 256, 28, 28, 512, 1, 2, 0, 1},
    {"resnet", "l2_1x1_512to128_14", 8, 512, 14, 14, 128, 1, 1, 0, 3},
    {"resnet", "l2_3x3_128to128_14", 8, 128, 14, 14, 128, 3, 1, 1, 3},
    {"resnet", "l3_1x1_512to256_14", 8, 512, 14, 14, 256, 1, 1, 0, 1},
    {"resnet", "l3_3x3s2_256to256_14", 8, 256, 14, 14, 256, 3, 2, 1, 1},
    {"resnet", "l3_1x1_256to1024_7", 8, 256, 7, 7, 1024, 1, 1, 0, 6},
    {"resnet", "l3_ds_1x1s2_512to1024_14", 8, 512, 14, 14, 1024, 1, 2, 0, 1},
    {"resnet", "l3_1x1_1024to256_7", 8, 1024, 7, 7, 256, 1, 1, 0, 5},
    {"resnet", "l3_3x3_256to256_7", 8, 256, 7, 7, 256, 3, 1, 1, 5},
    {"resnet", "l4_1x1_1024to512_7", 8, 1024, 7, 7, 512, 1, 1, 0, 1},
    {"resnet", "l4_3x3s2_512to512_7", 8, 512, 7, 7, 512, 3, 2, 1, 1},
    {"resnet", "l4_1x1_512to2048_4", 8, 512, 4, 4, 2048, 1, 1, 0, 3},
    {"resnet", "l4_ds_1x1s2_1024to2048_7", 8, 1024, 7, 7, 2048, 1, 2, 0, 1},
    {"resnet", "l4_1x1_2048to512_4", 8, 2048, 4, 4, 512, 1, 1, 0, 2},
    {"resnet", "l4_3x3_512to512_4", 8, 512, 4, 4, 512, 3, 1, 1, 2},
};

double process_cpu_seconds() {
  timespec t;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

// Wall and CPU time of a timed loop. On a shared, loaded machine the wall time measures
// the load; the CPU time per thread estimates the time with a core per thread.
struct Timer {
  std::chrono::steady_clock::time_point wall0 = std::chrono::steady_clock::now();
  double cpu0 = process_cpu_seconds();
  double wall() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  }
  double cpu_per_thread() const { return (process_cpu_seconds() - cpu0) / omp_get_max_threads(); }
};

ConvGeometry geometry(const ConvShape& s) {
  return ConvGeometry::make(s.N, s.Cin, s.H, s.W, s.Cout, s.k, s.stride, s.pad);
}

void fill_random(Tensor& t, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> d(-1.f, 1.f);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = d(rng);
}

// ---------------------------------------------------------------------------------------
// FMA throughput: 16 independent 512-bit accumulators per thread (two FMA pipes with
// 4-cycle latency need at least 8), so the loop is bound by FMA issue rate only.
double fma_kernel(int64_t iterations) {
#if defined(__AVX512F__)
  __m512 acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = _mm512_set1_ps(0.001f * j);
  const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-7f);
  for (int64_t i = 0; i < iterations; ++i)
    for (int j = 0; j < 16; ++j) acc[j] = _mm512_fmadd_ps(acc[j], a, b);
  __m512 s = acc[0];
  for (int j = 1; j < 16; ++j) s = _mm512_add_ps(s, acc[j]);
  float out[16];
  _mm512_storeu_ps(out, s);
  return out[0] + out[15];
#elif defined(__AVX2__) && defined(__FMA__)
  __m256 acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = _mm256_set1_ps(0.001f * j);
  const __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-7f);
  for (int64_t i = 0; i < iterations; ++i)
    for (int j = 0; j < 16; ++j) acc[j] = _mm256_fmadd_ps(acc[j], a, b);
  float out[8];
  __m256 s = acc[0];
  for (int j = 1; j < 16; ++j) s = _mm256_add_ps(s, acc[j]);
  _mm256_storeu_ps(out, s);
  return out[0];
#else
  float acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = 0.001f * j;
  for (int64_t i = 0; i < iterations; ++i)
    for (int j = 0; j < 16; ++j) acc[j] = acc[j] * 0.999999f + 1e-7f;
  return acc[0];
#endif
}

constexpr double kFlopsPerIteration =
#if defined(__AVX512F__)
    16 * 16 * 2;
#elif defined(__AVX2__) && defined(__FMA__)
    16 * 8 * 2;
#else
    16 * 2;
#endif

// GFLOP/s of `threads` threads each running the FMA loop.
double measure_fma_gflops(int threads, int64_t iterations) {
  const auto t0 = std::chrono::steady_clock::now();
  double sink = 0;
#pragma omp parallel num_threads(threads) reduction(+ : sink)
  sink += fma_kernel(iterations);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  benchmark::DoNotOptimize(sink);
  return kFlopsPerIteration * iterations * threads / s / 1e9;
}

// Per-CPU-second rate of the same loop, summed over the threads: the peak with a core
// per thread, whatever else runs on the machine.
double measure_fma_gflops_cpu(int threads, int64_t iterations) {
  double rate = 0;
#pragma omp parallel num_threads(threads) reduction(+ : rate)
  {
    timespec a, b;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &a);
    const double sink = fma_kernel(iterations);
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &b);
    benchmark::DoNotOptimize(sink);
    const double s = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    rate += kFlopsPerIteration * iterations / s / 1e9;
  }
  return rate;
}

struct Peak {
  double wall = 0, cpu = 0;  // GFLOP/s, all threads
};

// The all-threads peak, measured once (best of 3 short runs) for pct_peak.
const Peak& peak_gflops() {
  static const Peak peak = [] {
    Peak p;
    for (int i = 0; i < 3; ++i) {
      p.wall = std::max(p.wall, measure_fma_gflops(omp_get_max_threads(), 20'000'000));
      p.cpu = std::max(p.cpu, measure_fma_gflops_cpu(omp_get_max_threads(), 20'000'000));
    }
    return p;
  }();
  return peak;
}

void BM_fma_peak(benchmark::State& state) {
  const int threads =
      state.range(0) == 0 ? omp_get_max_threads() : static_cast<int>(state.range(0));
  double gflops = 0, gflops_cpu = 0;
  for (auto _ : state) {
    gflops = std::max(gflops, measure_fma_gflops(threads, 20'000'000));
    gflops_cpu = std::max(gflops_cpu, measure_fma_gflops_cpu(threads, 20'000'000));
  }
  state.counters["GFLOPs"] = gflops;
  state.counters["GFLOPs_cpu"] = gflops_cpu;
  state.counters["threads"] = threads;
}

// ---------------------------------------------------------------------------------------
// ForwardTraining: the forward in training mode, which keeps no packed operand or
// transform between calls (the weights change every step): Winograd transforms the
// weights in every call, im2col packs W in every call.
enum class Pass { Forward, BackwardData, BackwardWeights, ForwardTraining };

const char* pass_name(Pass p) {
  switch (p) {
    case Pass::Forward:
      return "fwd";
    case Pass::BackwardData:
      return "bwd_data";
    case Pass::BackwardWeights:
      return "bwd_weights";
    case Pass::ForwardTraining:
      return "fwd_train";
  }
  return "?";
}

void report(benchmark::State& state, const ConvShape& s, const Timer& timer, ConvAlgorithm ran) {
  const double flops = geometry(s).flops() * static_cast<double>(state.iterations());
  const double gflops = flops / timer.wall() / 1e9,
               gflops_cpu = flops / timer.cpu_per_thread() / 1e9;
  state.counters["GFLOPs"] = gflops;
  state.counters["pct_peak"] = 100.0 * gflops / peak_gflops().wall;
  state.counters["GFLOPs_cpu"] = gflops_cpu;
  state.counters["pct_peak_cpu"] = 100.0 * gflops_cpu / peak_gflops().cpu;
  state.counters["count"] = s.count;
  state.counters["N"] = s.N;
  state.counters["Cin"] = s.Cin;
  state.counters["H"] = s.H;
  state.counters["W"] = s.W;
  state.counters["Cout"] = s.Cout;
  state.counters["k"] = s.k;
  state.counters["stride"] = s.stride;
  state.counters["pad"] = s.pad;
  state.SetLabel(cullnet::nn::to_string(ran));
}

void BM_conv(benchmark::State& state, ConvShape s, Pass pass, ConvAlgorithm algorithm) {
  peak_gflops();
  const ConvGeometry g = geometry(s);
  Conv2d conv({s.Cin, s.Cout, s.k, s.stride, s.pad, false});
  conv.set_algorithm(algorithm);
  fill_random(conv.weight.value, 1);
  Tensor x({s.N, s.Cin, s.H, s.W}), dy({s.N, s.Cout, g.Ho, g.Wo}), dx(x.shape());
  fill_random(x, 2);
  fill_random(dy, 3);
  const float* w = conv.weight.value.data();
  ConvAlgorithm ran = ConvAlgorithm::Im2col;
  std::function<void()> run;
  if (pass == Pass::Forward) {
    conv.set_training(false);  // inference: transforms cached
    ran = conv.forward_algorithm(x.shape());
    run = [&] { benchmark::DoNotOptimize(conv.forward(x).data()); };
  } else if (pass == Pass::ForwardTraining) {
    conv.set_training(true);
    ran = conv.forward_algorithm(x.shape());
    run = [&] { benchmark::DoNotOptimize(conv.forward(x).data()); };
  } else if (pass == Pass::BackwardData) {
    ran = conv.backward_data_algorithm(x.shape());
    if (ran == ConvAlgorithm::Winograd) {
      run = [&] {  // training: the weights changed since the last step
        cullnet::nn::winograd_conv_backward_data_per_call(g, dy.data(), w, dx.data());
      };
    } else {
      run = [&] { cullnet::nn::im2col_conv_backward_data(g, dy.data(), w, dx.data()); };
    }
  } else {
    ran = conv.backward_weights_algorithm(x.shape());
    float* dw = conv.weight.grad.data();
    if (ran == ConvAlgorithm::Winograd)
      run = [&, dw] {
        cullnet::nn::winograd_conv_backward_weights(g, x.data(), dy.data(), dw, nullptr);
      };
    else
      run = [&, dw] {
        cullnet::nn::im2col_conv_backward_weights(g, x.data(), dy.data(), dw, nullptr);
      };
  }
  run();  // warm-up: workspaces and outputs reach their size
  const Timer timer;
  for (auto _ : state) run();
  report(state, s, timer, ran);
}

// Every conv of Darknet-53 + YOLOv3 head at 416, forward, in inference mode.
void BM_darknet53_fpn_conv_sum(benchmark::State& state, ConvAlgorithm algorithm) {
  peak_gflops();
  std::vector<std::unique_ptr<Conv2d>> convs;
  std::vector<std::unique_ptr<Tensor>> inputs;
  double flops = 0;
  for (const ConvShape& s : kDarknet) {
    inputs.push_back(std::make_unique<Tensor>(cullnet::nn::Shape{s.N, s.Cin, s.H, s.W}));
    fill_random(*inputs.back(), 4);
    for (int i = 0; i < s.count; ++i) {
      convs.push_back(std::make_unique<Conv2d>(
          cullnet::nn::Conv2dOptions{s.Cin, s.Cout, s.k, s.stride, s.pad, true}));
      fill_random(convs.back()->weight.value, 5 + i);
      convs.back()->set_algorithm(algorithm);
      convs.back()->set_training(false);
      flops += geometry(s).flops();
    }
  }
  const auto run = [&] {
    size_t c = 0;
    for (size_t i = 0; i < std::size(kDarknet); ++i)
      for (int j = 0; j < kDarknet[i].count; ++j)
        benchmark::DoNotOptimize(convs[c++]->forward(*inputs[i]).data());
  };
  run();
  const Timer timer;
  for (auto _ : state) run();
  const double per = timer.wall() / static_cast<double>(state.iterations());
  const double per_cpu = timer.cpu_per_thread() / static_cast<double>(state.iterations());
  state.counters["ms"] = per * 1e3;
  state.counters["ms_cpu"] = per_cpu * 1e3;
  state.counters["convs"] = static_cast<double>(convs.size());
  state.counters["GFLOP"] = flops / 1e9;
  state.counters["GFLOPs"] = flops / per / 1e9;
  state.counters["pct_peak"] = 100.0 * flops / per / 1e9 / peak_gflops().wall;
  state.counters["GFLOPs_cpu"] = flops / per_cpu / 1e9;
  state.SetLabel(cullnet::nn::to_string(algorithm));
}

void register_all() {
  benchmark::RegisterBenchmark("fma_peak", BM_fma_peak)
      ->Arg(1)
      ->Arg(0)  // 0: all threads
      ->Iterations(3)
      ->UseRealTime()
      ->Unit(benchmark::kMillisecond);
  for (ConvAlgorithm a : {ConvAlgorithm::Auto, ConvAlgorithm::Im2col})
    benchmark::RegisterBenchmark(("darknet53_fpn_conv_sum/" + cullnet::nn::to_string(a)).c_str(),
                                 [a](benchmark::State& st) { BM_darknet53_fpn_conv_sum(st, a); })
        ->UseRealTime()
        ->Unit(benchmark::kMillisecond);
  for (const auto* table : {&kDarknet, &kResNet})
    for (const ConvShape& s : *table)
      for (Pass p :
           {Pass::Forward, Pass::BackwardData, Pass::BackwardWeights, Pass::ForwardTraining}) {
        std::vector<ConvAlgorithm> algorithms = {ConvAlgorithm::Auto};
        const bool winograd = s.k == 3 && s.stride == 1;
        if (winograd) {  // both candidates, to see what Auto chose against
          algorithms.push_back(ConvAlgorithm::Im2col);
          algorithms.push_back(ConvAlgorithm::Winograd);
        }
        for (ConvAlgorithm a : algorithms)
          benchmark::RegisterBenchmark((std::string("conv/") + s.net + "/" + s.name + "/" +
                                        pass_name(p) + "/" + cullnet::nn::to_string(a))
                                           .c_str(),
                                       [s, p, a](benchmark::State& st) { BM_conv(st, s, p, a); })
              ->UseRealTime()
              ->Unit(benchmark::kMillisecond);
      }
}

}  // namespace

int main(int argc, char** argv) {
  register_all();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
