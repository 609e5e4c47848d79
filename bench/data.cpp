// Data pipeline throughput: the training loader (decode + augment + resize to 416x416 on
// worker threads) in images/s, and the synthetic data generator in images/s.
//   bench_data --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <filesystem>
#include <string>

#include "data/background.h"
#include "data/bop.h"
#include "data/bop_writer.h"
#include "data/loader.h"
#include "data/resample.h"
#include "data/synth.h"
#include "pose/mesh.h"
#include "render/image.h"
#include "render/primitives.h"

namespace {

namespace fs = std::filesystem;
using namespace cullnet;

// A BOP folder of 640x480 PNG images (procedural backgrounds with a square "object" and
// its mask), written once per process.
struct RemoveAtExit {
  std::string path;
  ~RemoveAtExit() {
    if (!path.empty()) fs::remove_all(path);
  }
};

const std::string& bench_dataset() {
  static RemoveAtExit cleanup;
  static const std::string root = [] {
    const fs::path dir =
        fs::temp_directory_path() / ("cullnet_bench_data_" + std::to_string(::getpid()));
    fs::create_directories(dir / "train" / "000001" / "rgb");
    fs::create_directories(dir / "train" / "000001" / "mask_visib");
    const pose::Intrinsics K{572.4114, 573.57043, 325.2611, 242.04899};
    data::ObjectInfo obj;
    obj.id = 1;
    obj.min = Eigen::Vector3d(-0.05, -0.05, -0.05);
    obj.size = Eigen::Vector3d(0.1, 0.1, 0.1);
    obj.diameter = obj.size.norm();
    data::write_bop_camera(dir.string(), K, 640, 480);
    data::write_bop_models_info(dir.string(), {obj});
    std::vector<data::BopFrame> frames;
    data::Rng rng(1);
    for (int i = 0; i < 32; ++i) {
      render::Image im =
          data::procedural_background(640, 480, static_cast<data::ProceduralKind>(i % 3), rng);
      render::Image mask(640, 480, 1);
      for (int y = 180; y < 300; ++y)
        for (int x = 260; x < 380; ++x) mask.pixel(x, y)[0] = 255;
      char name[16];
      std::snprintf(name, sizeof name, "%06d", i);
      render::save_image((dir / "train" / "000001" / "rgb" / (std::string(name) + ".png")).string(),
                         im);
      render::save_image(
          (dir / "train" / "000001" / "mask_visib" / (std::string(name) + "_000000.png")).string(),
          mask);
      data::BopFrame f;
      f.image_id = i;
      f.K = K;
      data::BopFrame::Gt gt;
      gt.obj_id = 1;
      gt.pose.t = Eigen::Vector3d(0, 0, 0.8);
      f.gts.push_back(gt);
      frames.push_back(f);
    }
    data::write_bop_scene((dir / "train" / "000001").string(), frames);
    cleanup.path = dir.string();
    return dir.string();
  }();
  return root;
}

// Args: workers, fast resample path (1/0).
void BM_LoaderAugment416(benchmark::State& state) {
  const data::Dataset ds = data::read_bop(bench_dataset(), "train");
  data::LoaderOptions opt;
  opt.width = opt.height = 416;
  opt.batch_size = 8;
  opt.workers = static_cast<int>(state.range(0));
  opt.augment = true;
  data::set_resample_fast_path(state.range(1) != 0);
  data::Loader loader(ds, opt);
  data::Batch batch;
  int epoch = 0;
  int64_t images = 0;
  for (auto _ : state) {
    if (!loader.next(batch)) {
      loader.start_epoch(++epoch);
      loader.next(batch);
    }
    images += batch.size();
    benchmark::DoNotOptimize(batch.images.data());
  }
  data::set_resample_fast_path(true);
  state.counters["images/s"] =
      benchmark::Counter(static_cast<double>(images), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_LoaderAugment416)
    ->Args({0, 1})
    ->Args({2, 1})
    ->Args({2, 0})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// The parts of one loader image: PNG decode, augmentation (warp + background + HSV).
void BM_DecodePng640x480(benchmark::State& state) {
  const std::string path = bench_dataset() + "/train/000001/rgb/000000.png";
  for (auto _ : state) benchmark::DoNotOptimize(render::load_image(path).data.data());
  state.counters["images/s"] = benchmark::Counter(1, benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_DecodePng640x480)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_Augment640To416(benchmark::State& state) {
  data::Rng rng(2);
  const render::Image im = data::procedural_background(640, 480, data::ProceduralKind::kNoise, rng);
  render::Image mask(640, 480, 1);
  for (int y = 180; y < 300; ++y)
    for (int x = 260; x < 380; ++x) mask.pixel(x, y)[0] = 255;
  data::AugmentOptions opt;
  opt.background_probability = state.range(0) ? 1.0 : 0.0;
  const data::BackgroundSource bg;
  render::Image out, out_mask;
  for (auto _ : state) {
    const data::AugmentParams p = data::sample_augment(640, 480, opt, rng);
    data::augment(im, mask, 416, 416, p, opt, &bg, rng, out, out_mask);
    benchmark::DoNotOptimize(out.data.data());
  }
  state.counters["images/s"] = benchmark::Counter(1, benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_Augment640To416)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// `cullnet synth` throughput: 640x480 PNG images of glmark2's horse (7k triangles) or,
// without glmark2-data, a 5k-triangle icosphere; all cores (OpenMP over images).
void BM_Synth640x480(benchmark::State& state) {
  const std::string horse = "/usr/share/glmark2/models/horse.3ds";
  const pose::Mesh mesh =
      fs::exists(horse) ? pose::load_mesh(horse, 0.08) : render::make_icosphere(0.07, 4);
  const fs::path out =
      fs::temp_directory_path() / ("cullnet_bench_synth_" + std::to_string(::getpid()));
  data::SynthOptions opt;
  opt.count = 8;
  int64_t images = 0;
  for (auto _ : state) {
    opt.seed = static_cast<uint64_t>(images);
    data::synthesize(mesh, out.string(), opt);
    images += opt.count;
  }
  fs::remove_all(out);
  state.counters["images/s"] =
      benchmark::Counter(static_cast<double>(images), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_Synth640x480)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
