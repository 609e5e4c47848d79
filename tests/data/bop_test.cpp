#include "data/bop.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>

#include "data_test_util.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;
using testing::TempDir;

void expect_error(const std::function<void()>& f, const std::vector<std::string>& parts) {
  try {
    f();
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    for (const std::string& p : parts)
      EXPECT_NE(std::string(e.what()).find(p), std::string::npos) << e.what() << " lacks " << p;
  }
}

void write(const fs::path& p, const std::string& text) {
  std::ofstream(p) << text;
}

TEST(Bop, ReadsBackWhatWasWritten) {
  TempDir dir;
  const auto poses = testing::write_marker_dataset(dir.str(), "train", 3, 64, 48, 7);
  const Dataset ds = read_bop(dir.str(), "train");
  ASSERT_EQ(ds.samples.size(), 3u);
  ASSERT_EQ(ds.objects.size(), 1u);
  const ObjectInfo& o = ds.objects.at(1);
  EXPECT_NEAR(o.size.x(), 0.08, 1e-12);
  EXPECT_NEAR(o.min.y(), -0.03, 1e-12);
  EXPECT_FALSE(o.symmetric);
  EXPECT_DOUBLE_EQ(o.model_scale, 1e-3);
  for (int i = 0; i < 3; ++i) {
    const Sample& s = ds.samples[i];
    EXPECT_EQ(s.width, 64);
    EXPECT_EQ(s.height, 48);
    EXPECT_DOUBLE_EQ(s.K.fx, testing::kTestK.fx);
    EXPECT_DOUBLE_EQ(s.K.cy, testing::kTestK.cy);
    EXPECT_TRUE(fs::exists(s.image_path)) << s.image_path;
    ASSERT_EQ(s.instances.size(), 1u);
    const Instance& inst = s.instances[0];
    EXPECT_EQ(inst.obj_id, 1);
    EXPECT_LT((inst.pose.R - poses[i].R).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((inst.pose.t - poses[i].t).cwiseAbs().maxCoeff(), 1e-9);  // metres
    EXPECT_TRUE(inst.mask_path.empty());
    EXPECT_TRUE(fs::exists(inst.mask_visib_path));
    EXPECT_DOUBLE_EQ(inst.visib_fract, 1.0);
  }
  EXPECT_EQ(ds.samples[2].id, "train/000001/000002");
  EXPECT_TRUE(ds.skipped.empty());
}

TEST(Bop, TranslationIsMillimetresInTheFile) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 1, 32, 32, 1);
  const Dataset ds = read_bop(dir.str(), "train");
  std::ifstream in(dir.path() / "train" / "000001" / "scene_gt.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  const double tz_mm = j["0"][0]["cam_t_m2c"][2].get<double>();
  EXPECT_NEAR(tz_mm * 1e-3, ds.samples[0].instances[0].pose.t.z(), 1e-12);
  EXPECT_GT(tz_mm, 100.0);  // 0.5..1 m written as 500..1000 mm
}

TEST(Bop, SymmetriesAndJpegImages) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "test", 1, 32, 32, 2);
  ObjectInfo o = testing::box_object(1);
  o.symmetric = true;
  write_bop_models_info(dir.str(), {o});
  const fs::path rgb = dir.path() / "test" / "000001" / "rgb";
  const render::Image im = render::load_image((rgb / "000000.png").string());
  fs::remove(rgb / "000000.png");
  render::save_image((rgb / "000000.jpg").string(), im);
  const Dataset ds = read_bop(dir.str(), "test");
  EXPECT_TRUE(ds.objects.at(1).symmetric);
  EXPECT_EQ(fs::path(ds.samples[0].image_path).extension(), ".jpg");
}

TEST(Bop, MissingFilesAreNamed) {
  TempDir dir;
  expect_error([&] { read_bop(dir.str(), "train"); }, {"train", "does not exist"});
  testing::write_marker_dataset(dir.str(), "train", 2, 32, 32, 3);
  fs::remove(dir.path() / "train" / "000001" / "scene_gt.json");
  expect_error([&] { read_bop(dir.str(), "train"); }, {"scene_gt.json", "missing"});
  fs::remove(dir.path() / "models" / "models_info.json");
  expect_error([&] { read_bop(dir.str(), "train"); }, {"models_info.json", "missing"});
}

TEST(Bop, UnparsableJsonIsNamed) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 1, 32, 32, 4);
  write(dir.path() / "train" / "000001" / "scene_camera.json", "{\"0\": {\"cam_K\": [1, 2,");
  expect_error([&] { read_bop(dir.str(), "train"); }, {"scene_camera.json", "not valid JSON"});
  write(dir.path() / "train" / "000001" / "scene_camera.json", "{\"0\": {\"cam_K\": [1, 2]}}");
  expect_error([&] { read_bop(dir.str(), "train"); }, {"scene_camera.json", "cam_K", "9 numbers"});
}

// Replaces image 1's rotation with a scaled one (not orthonormal).
void corrupt_rotation(const fs::path& root, double scale) {
  const fs::path p = root / "train" / "000001" / "scene_gt.json";
  nlohmann::json j = nlohmann::json::parse(std::ifstream(p));
  for (auto& v : j["1"][0]["cam_R_m2c"]) v = v.get<double>() * scale;
  write(p, j.dump());
}

TEST(Bop, RejectsNonRotationsAndSkipsThemOnRequest) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 3, 32, 32, 5);
  corrupt_rotation(dir.path(), 1.01);
  expect_error([&] { read_bop(dir.str(), "train"); },
               {"scene_gt.json", "image 1", "not a rotation"});
  ReadOptions opt;
  opt.skip_bad = true;
  const Dataset ds = read_bop(dir.str(), "train", opt);
  EXPECT_EQ(ds.samples.size(), 2u);
  ASSERT_EQ(ds.skipped.size(), 1u);
  EXPECT_NE(ds.skipped[0].find("not a rotation"), std::string::npos);
  // A reflection (det = -1) is not a rotation either.
  corrupt_rotation(dir.path(), -1.0 / 1.01);
  expect_error([&] { read_bop(dir.str(), "train"); }, {"det"});
}

TEST(Bop, ImageOfTheWrongSizeIsCaughtWhenVerifying) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 2, 32, 32, 6);
  const fs::path img = dir.path() / "train" / "000001" / "rgb" / "000001.png";
  render::save_image(img.string(), render::Image(40, 32, 3));
  EXPECT_EQ(read_bop(dir.str(), "train").samples.size(), 2u);  // not decoded by default
  ReadOptions opt;
  opt.verify_images = true;
  expect_error([&] { read_bop(dir.str(), "train", opt); }, {"000001.png", "40x32", "32x32"});
  opt.skip_bad = true;
  const Dataset ds = read_bop(dir.str(), "train", opt);
  EXPECT_EQ(ds.samples.size(), 1u);
  EXPECT_EQ(ds.skipped.size(), 1u);
}

TEST(Bop, CheckRotation) {
  EXPECT_NO_THROW(check_rotation(Eigen::Matrix3d::Identity(), 1e-6, "x"));
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  R(2, 2) = -1;
  EXPECT_THROW(check_rotation(R, 1e-6, "x"), DataError);
  R(2, 2) = std::nan("");
  EXPECT_THROW(check_rotation(R, 1e-6, "x"), DataError);
}

}  // namespace
}  // namespace cullnet::data
