#include "data/synth.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "data/bop.h"
#include "data/loader.h"
#include "data_test_util.h"
#include "render/primitives.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;
using testing::TempDir;

// A box with red vertices on its -z half and blue on its +z half.
pose::Mesh coloured_box() {
  pose::Mesh m = render::make_box({-0.04, -0.03, -0.02}, {0.05, 0.03, 0.04});
  m.colors.resize(3, m.vertices.cols());
  for (Eigen::Index v = 0; v < m.vertices.cols(); ++v)
    m.colors.col(v) = m.vertices(2, v) < 0 ? Eigen::Vector3f(0.9f, 0.1f, 0.1f)
                                           : Eigen::Vector3f(0.1f, 0.1f, 0.9f);
  return m;
}

SynthOptions small_options(uint64_t seed) {
  SynthOptions o;
  o.count = testing::sanitized() ? 4 : 6;
  o.seed = seed;
  o.width = 160;
  o.height = 120;
  o.K = {143.1, 143.4, 79.5, 59.5};
  o.test_fraction = 0.34;
  return o;
}

std::string slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Every file under a, relative path -> bytes.
std::map<std::string, std::string> tree(const fs::path& a) {
  std::map<std::string, std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(a))
    if (e.is_regular_file()) out[fs::relative(e.path(), a).string()] = slurp(e.path());
  return out;
}

TEST(Synth, WritesBopThatReadsBack) {
  TempDir dir;
  const SynthOptions opt = small_options(5);
  const SynthSummary sum = synthesize(coloured_box(), dir.str(), opt);
  EXPECT_EQ(sum.train + sum.test, opt.count);
  EXPECT_EQ(sum.test, static_cast<int>(std::lround(opt.count * 0.34)));
  const Dataset train = read_bop(dir.str(), "train"), test = read_bop(dir.str(), "test");
  ASSERT_EQ(static_cast<int>(train.samples.size()), sum.train);
  ASSERT_EQ(static_cast<int>(test.samples.size()), sum.test);
  const ObjectInfo& o = train.objects.at(1);
  EXPECT_NEAR(o.size.x(), 0.09, 1e-9);
  EXPECT_NEAR(o.min.z(), -0.02, 1e-9);
  EXPECT_TRUE(fs::exists(o.model_path));
  // The PLY (mm) loads back to the same box in metres.
  const pose::Mesh back = pose::load_mesh(o.model_path, o.model_scale);
  EXPECT_NEAR(back.vertices.row(0).maxCoeff(), 0.05, 1e-9);
  for (const Sample& s : train.samples) {
    EXPECT_EQ(s.width, 160);
    EXPECT_DOUBLE_EQ(s.K.fx, 143.1);
    const Instance& inst = s.instances[0];
    const render::Image rgb = render::load_image(s.image_path);
    const render::Image mask = render::load_image(inst.mask_visib_path, true);
    ASSERT_EQ(rgb.width, 160);
    // The box centre projects inside the silhouette (a box is convex).
    const Eigen::Vector2d c = pose::project(s.K, inst.pose, Eigen::Vector3d(o.min + 0.5 * o.size));
    EXPECT_EQ(
        mask.pixel(static_cast<int>(std::lround(c.x())), static_cast<int>(std::lround(c.y())))[0],
        255);
    // Object pixels are shaded vertex colours: red or blue dominate green.
    int object = 0, coloured = 0;
    for (int i = 0; i < 160 * 120; ++i)
      if (mask.data[i]) {
        ++object;
        const uint8_t* p = &rgb.data[3 * i];
        if (std::max(p[0], p[2]) > p[1] + 20) ++coloured;
      }
    EXPECT_GT(object, 100);
    EXPECT_GT(coloured, object * 9 / 10);
    // The object is fully in view: its silhouette does not touch the border.
    for (int x = 0; x < 160; ++x) EXPECT_EQ(mask.pixel(x, 0)[0] | mask.pixel(x, 119)[0], 0);
  }
  std::ifstream info(dir.path() / "train" / "000001" / "scene_gt_info.json");
  const nlohmann::json j = nlohmann::json::parse(info);
  EXPECT_GT(j["0"][0]["px_count_visib"].get<int>(), 100);
  EXPECT_EQ(j["0"][0]["px_count_visib"], j["0"][0]["px_count_all"]);
}

TEST(Synth, SameSeedSameFiles) {
  TempDir a, b, c;
  synthesize(coloured_box(), a.str(), small_options(9));
  synthesize(coloured_box(), b.str(), small_options(9));
  synthesize(coloured_box(), c.str(), small_options(10));
  const auto ta = tree(a.path()), tb = tree(b.path()), tc = tree(c.path());
  ASSERT_GT(ta.size(), 10u);
  EXPECT_TRUE(ta == tb);
  EXPECT_NE(ta.at("train/000001/rgb/000000.png"), tc.at("train/000001/rgb/000000.png"));
}

// The look (highlights, light colour, blur, noise, JPEG) changes the pixels but not the
// geometry: views, masks and ground truth are those of the plain render of the same seed.
TEST(Synth, EffectsChangePixelsNotGeometry) {
  TempDir a, b;
  SynthOptions plain = small_options(4);
  plain.effects = false;
  SynthOptions look = small_options(4);
  look.jpeg_probability = 1.0;
  synthesize(coloured_box(), a.str(), plain);
  synthesize(coloured_box(), b.str(), look);
  const auto ta = tree(a.path()), tb = tree(b.path());
  ASSERT_EQ(ta.size(), tb.size());
  int rgb = 0;
  for (const auto& [name, bytes] : ta) {
    if (name.find("/rgb/") != std::string::npos) {
      EXPECT_NE(bytes, tb.at(name)) << name;
      ++rgb;
    } else {
      EXPECT_EQ(bytes, tb.at(name)) << name;  // masks, scene_gt, camera, models
    }
  }
  EXPECT_EQ(rgb, plain.count);
  look.jpeg_quality_min = 0;
  EXPECT_THROW(synthesize(coloured_box(), b.str(), look), std::invalid_argument);
}

// --backgrounds reads a folder tree and skips files that are not images.
TEST(Synth, BackgroundsFromAFolderTree) {
  TempDir bg, out;
  render::Image photo(80, 60, 3);
  for (int y = 0; y < 60; ++y)
    for (int x = 0; x < 80; ++x) {
      uint8_t* p = photo.pixel(x, y);
      p[0] = static_cast<uint8_t>(3 * x), p[1] = static_cast<uint8_t>(4 * y), p[2] = 60;
    }
  fs::create_directories(bg.path() / "nature" / "deep");
  render::save_image((bg.path() / "nature" / "deep" / "photo.jpg").string(), photo);
  std::ofstream(bg.path() / "nature" / "broken.png") << "not a png";
  SynthOptions opt = small_options(3);
  opt.count = 2;
  opt.backgrounds = bg.str();
  const SynthSummary sum = synthesize(coloured_box(), out.str(), opt);
  EXPECT_EQ(sum.train + sum.test, 2);
}

TEST(Synth, FeedsTheLoader) {
  TempDir dir;
  synthesize(coloured_box(), dir.str(), small_options(2));
  const Dataset ds = read_bop(dir.str(), "train");
  LoaderOptions lo;
  lo.width = lo.height = 64;
  lo.batch_size = 2;
  lo.workers = 1;
  lo.augment_options.jitter = 0.1;
  Loader loader(ds, lo);
  Batch b;
  int inside = 0;
  while (loader.next(b))
    for (int n = 0; n < b.size(); ++n) {
      const Eigen::Matrix2Xd& k = b.targets[n][0].keypoints;
      const int x = static_cast<int>(std::lround(k(0, 0))),
                y = static_cast<int>(std::lround(k(1, 0)));
      if (x >= 0 && y >= 0 && x < 64 && y < 64) inside += b.masks.at(n, 0, y, x) == 1.0f;
    }
  EXPECT_GE(inside, 3);
}

// The demo's real meshes (Debian's glmark2-data) load and render at the documented
// --mesh-scale (the files are in arbitrary units; these give ~15 cm objects).
TEST(Synth, Glmark2MeshesRender) {
  const std::pair<const char*, double> meshes[] = {
      {"horse.3ds", 0.08}, {"cat.3ds", 0.03}, {"bunny.obj", 0.06}};
  for (const auto& [name, scale] : meshes) {
    const std::string path = std::string("/usr/share/glmark2/models/") + name;
    if (!fs::exists(path)) GTEST_SKIP() << "glmark2-data is not installed";
    const pose::Mesh mesh = pose::load_mesh(path, scale);
    TempDir dir;
    SynthOptions opt = small_options(1);
    opt.count = 1;
    opt.test_fraction = 0;
    const SynthSummary sum = synthesize(mesh, dir.str(), opt);
    EXPECT_EQ(sum.train, 1);
    const Dataset ds = read_bop(dir.str(), "train");
    EXPECT_NEAR(ds.objects.at(1).diameter, 0.15, 0.05) << name;
    const render::Image mask = render::load_image(ds.samples[0].instances[0].mask_visib_path, true);
    int count = 0;
    for (uint8_t v : mask.data) count += v != 0;
    EXPECT_GT(count, 200) << name;
  }
}

TEST(Synth, BadOptions) {
  TempDir dir;
  SynthOptions opt = small_options(1);
  opt.count = 0;
  EXPECT_THROW(synthesize(coloured_box(), dir.str(), opt), std::invalid_argument);
  opt = small_options(1);
  opt.backgrounds = (dir.path() / "missing").string();
  EXPECT_THROW(synthesize(coloured_box(), dir.str(), opt), DataError);
}

}  // namespace
}  // namespace cullnet::data
