// The non-convolution layers at the shapes of our two networks, fast path (arg 0) vs the
// plain-loop reference (arg 1). Counter GB/s: bytes of x read + y written per call
// (backward: x and dy read, dx written), a memory-bound layer's figure of merit.
//   bn_train_*     KPN (Darknet-53 at 416): BatchNorm2d training forward + backward
//   bn_infer_*     KPN inference forward (before BN folding into the conv)
//   gn_train_*     CullNet (ResNet-50-GN, 8 patches of 112x112): forward + backward
//   gn_relu_*, gn_add_relu_*: CullNet's ReLU(GN(x)) and ReLU(GN(x) + r) (32 channels per
//                  group), arg 0: GroupNorm's fused epilogue, arg 1: separate GroupNorm,
//                  Add and ReLU layers (both fast paths); second arg 0: inference forward,
//                  1: forward + backward
//   leaky_*, maxpool_stem, upsample_*, concat_*, add_*: single ops at their network shapes
#include <benchmark/benchmark.h>

#include <random>

#include "nn/layers/activation.h"
#include "nn/layers/batchnorm2d.h"
#include "nn/layers/groupnorm.h"
#include "nn/layers/merge.h"
#include "nn/layers/pooling.h"
#include "nn/layers/upsample.h"

namespace {

using namespace cullnet::nn;

Tensor random_tensor(const Shape& s, uint32_t seed) {
  Tensor t(s);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = u(rng);
  return t;
}

void set_bytes(benchmark::State& state, double bytes_per_iter) {
  state.counters["GB/s"] = benchmark::Counter(
      bytes_per_iter, benchmark::Counter::kIsIterationInvariantRate, benchmark::Counter::kIs1000);
}

template <class L>
void run_layer(benchmark::State& state, L& layer, const Shape& shape, bool with_backward) {
  layer.set_use_reference(state.range(0) != 0);
  const Tensor x = random_tensor(shape, 1);
  const Tensor& y0 = layer.forward(x);
  const Tensor dy = random_tensor(y0.shape(), 2);
  for (auto _ : state) {
    const Tensor& y = layer.forward(x);
    benchmark::DoNotOptimize(y.data());
    if (with_backward) benchmark::DoNotOptimize(layer.backward(dy).data());
  }
  const double io = 4.0 * (x.numel() + y0.numel());
  set_bytes(state, with_backward ? io + 4.0 * (y0.numel() + 2 * x.numel()) : io);
}

void bn_train(benchmark::State& state, Shape s) {
  BatchNorm2d bn(s[1]);
  run_layer(state, bn, s, true);
}
void bn_infer(benchmark::State& state, Shape s) {
  BatchNorm2d bn(s[1]);
  bn.set_training(false);
  run_layer(state, bn, s, false);
}
void gn_train(benchmark::State& state, Shape s) {
  GroupNorm gn(32, s[1]);
  run_layer(state, gn, s, true);
}
void leaky(benchmark::State& state, Shape s) {
  LeakyReLU l(0.1f);
  run_layer(state, l, s, true);
}
void maxpool_stem(benchmark::State& state, Shape s) {
  MaxPool2d p(3, 2, 1);
  run_layer(state, p, s, true);
}
void upsample(benchmark::State& state, Shape s) {
  Upsample2x u;
  run_layer(state, u, s, true);
}

void concat(benchmark::State& state, Shape a, Shape b) {
  Concat cat;
  cat.set_use_reference(state.range(0) != 0);
  const Tensor ta = random_tensor(a, 1), tb = random_tensor(b, 2);
  for (auto _ : state) benchmark::DoNotOptimize(cat.forward(ta, tb).data());
  set_bytes(state, 8.0 * (ta.numel() + tb.numel()));
}

void add(benchmark::State& state, Shape s) {
  Add a;
  a.set_use_reference(state.range(0) != 0);
  const Tensor x = random_tensor(s, 1), y = random_tensor(s, 2);
  for (auto _ : state) benchmark::DoNotOptimize(a.forward(x, y).data());
  set_bytes(state, 12.0 * x.numel());
}

void gn_epilogue(benchmark::State& state, Shape s, bool residual) {
  const bool separate = state.range(0) != 0, with_backward = state.range(1) != 0;
  GroupNorm gn(s[1] / 32, s[1]);
  gn.set_relu(!separate);
  ReLU relu;
  Add add;
  const Tensor x = random_tensor(s, 1), r = random_tensor(s, 2), dy = random_tensor(s, 3);
  auto step = [&] {
    const Tensor* y;
    if (separate) {
      y = &gn.forward(x);
      if (residual) y = &add.forward(*y, r);
      y = &relu.forward(*y);
    } else {
      y = residual ? &gn.forward(x, r) : &gn.forward(x);
    }
    benchmark::DoNotOptimize(y->data());
    if (with_backward) {
      // dL/dr: the fused layer's residual_grad(), or the ReLU's dx that Add hands on.
      const Tensor& dx = separate ? gn.backward(add.backward(relu.backward(dy))) : gn.backward(dy);
      benchmark::DoNotOptimize(dx.data());
    }
  };
  step();  // first touch of every buffer
  for (auto _ : state) step();
  const double n = static_cast<double>(x.numel());
  // Minimal traffic: forward reads x (and r), writes y; backward reads x, y, dy, writes dx
  // (and dL/dr).
  const double fwd = 4.0 * n * (residual ? 3 : 2), bwd = 4.0 * n * (residual ? 5 : 4);
  set_bytes(state, with_backward ? fwd + bwd : fwd);
}
void gn_relu(benchmark::State& state, Shape s) {
  gn_epilogue(state, s, false);
}
void gn_add_relu(benchmark::State& state, Shape s) {
  gn_epilogue(state, s, true);
}

#define EPILOGUE_BENCH(fn, name, shape)    \
  BENCHMARK_CAPTURE(fn, name, shape)       \
      ->ArgsProduct({{0, 1}, {0, 1}})      \
      ->ArgNames({"separate", "backward"}) \
      ->Unit(benchmark::kMillisecond)

EPILOGUE_BENCH(gn_relu, cullnet_stem_6x64x56x56, (Shape{6, 64, 56, 56}));
EPILOGUE_BENCH(gn_relu, cullnet_8x64x28x28, (Shape{8, 64, 28, 28}));
EPILOGUE_BENCH(gn_add_relu, cullnet_8x256x28x28, (Shape{8, 256, 28, 28}));
EPILOGUE_BENCH(gn_add_relu, cullnet_6x1024x7x7, (Shape{6, 1024, 7, 7}));
EPILOGUE_BENCH(gn_add_relu, cullnet_8x2048x4x4, (Shape{8, 2048, 4, 4}));

#define LAYER_BENCH(fn, name, ...) \
  BENCHMARK_CAPTURE(fn, name, __VA_ARGS__)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)

LAYER_BENCH(bn_train, kpn_64x208x208, Shape{1, 64, 208, 208});
LAYER_BENCH(bn_train, kpn_256x52x52, Shape{1, 256, 52, 52});
LAYER_BENCH(bn_infer, kpn_64x208x208, Shape{1, 64, 208, 208});
LAYER_BENCH(gn_train, cullnet_8x256x28x28, Shape{8, 256, 28, 28});
LAYER_BENCH(gn_train, cullnet_8x2048x4x4, Shape{8, 2048, 4, 4});
LAYER_BENCH(leaky, kpn_64x208x208, Shape{1, 64, 208, 208});
LAYER_BENCH(maxpool_stem, cullnet_8x64x56x56, Shape{8, 64, 56, 56});
LAYER_BENCH(upsample, kpn_128x26x26, Shape{1, 128, 26, 26});
LAYER_BENCH(concat, kpn_128_256x52x52, Shape{1, 128, 52, 52}, Shape{1, 256, 52, 52});
LAYER_BENCH(add, kpn_128x104x104, Shape{1, 128, 104, 104});

}  // namespace

BENCHMARK_MAIN();
