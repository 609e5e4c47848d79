#include "data/bop.h"

#include <gtest/gtest.h>

#include <Eigen/LU>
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
  EXPECT_TRUE(ds.summary.skipped.empty());
  EXPECT_EQ(ds.summary.rotations_repaired, 0);  // written at full precision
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

nlohmann::json read_json_file(const fs::path& p) {
  return nlohmann::json::parse(std::ifstream(p));
}

void set_rotation(nlohmann::json& gt, const Eigen::Matrix3d& R) {
  nlohmann::json r = nlohmann::json::array();
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) r.push_back(R(a, b));  // row-major
  gt["cam_R_m2c"] = r;
}

double orthogonality_error(const Eigen::Matrix3d& R) {
  return (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
}

bool contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

// Every rotation the reader returns is one (orthonormal, det +1) to round-off.
void expect_rotations(const Dataset& ds) {
  for (const Sample& s : ds.samples)
    for (const Instance& inst : s.instances) {
      EXPECT_LT(orthogonality_error(inst.pose.R), 1e-12) << s.id << " obj " << inst.obj_id;
      EXPECT_NEAR(inst.pose.R.determinant(), 1.0, 1e-12) << s.id << " obj " << inst.obj_id;
    }
}

TEST(Bop, RoundedRotationsAreReorthogonalised) {
  TempDir dir;
  const auto poses = testing::write_marker_dataset(dir.str(), "train", 4, 32, 32, 5);
  const fs::path p = dir.path() / "train" / "000001" / "scene_gt.json";
  nlohmann::json j = read_json_file(p);
  // Image 0 to 4 decimals, image 1 to 6 (as BOP's files), image 2 stretched to the worst
  // that public BOP files hold, image 3 at full precision.
  set_rotation(j["0"][0], testing::rounded(poses[0].R, 4));
  set_rotation(j["1"][0], testing::rounded(poses[1].R, 6));
  const Eigen::Matrix3d worst = testing::stretched(poses[2].R, 0.00465, 0.002);
  ASSERT_GT(orthogonality_error(worst), 0.009);
  ASSERT_NEAR(worst.determinant(), 1.014, 1e-3);
  set_rotation(j["2"][0], worst);
  write(p, j.dump());

  const Dataset ds = read_bop(dir.str(), "train");
  ASSERT_EQ(ds.samples.size(), 4u);
  expect_rotations(ds);
  const auto R = [&](int i) { return ds.samples[static_cast<size_t>(i)].instances[0].pose.R; };
  EXPECT_LT((R(0) - poses[0].R).cwiseAbs().maxCoeff(), 2e-4);
  EXPECT_LT((R(1) - poses[1].R).cwiseAbs().maxCoeff(), 2e-6);
  EXPECT_LT((R(2) - poses[2].R).cwiseAbs().maxCoeff(), 1e-12);  // polar factor of R S is R
  EXPECT_EQ(R(3), poses[3].R);  // exact rotations are kept bit for bit
  EXPECT_EQ(ds.summary.reader, "read_bop");
  EXPECT_EQ(ds.summary.rotations_repaired, 3);
  EXPECT_NEAR(ds.summary.max_rotation_error, orthogonality_error(worst), 1e-15);
  EXPECT_EQ(ds.summary.instances_skipped, 0);
  EXPECT_TRUE(ds.summary.skipped.empty());
  const std::string line = summary_line(ds);
  EXPECT_TRUE(contains(line, "read_bop: 4 images, 4 instances")) << line;
  EXPECT_TRUE(contains(line, "3 rotations re-orthogonalised")) << line;
}

TEST(Bop, ReflectionsAndNonRotationsAreSkippedAndReported) {
  TempDir dir;
  const testing::LmoFixture fx = testing::write_lmo_like_dataset(dir.str(), 3, 32, 24, 8);
  const fs::path p = fx.scene / "scene_gt.json";
  nlohmann::json j = read_json_file(p);
  // Image 0 instance 2: a reflection; image 2 instance 4: scaled by 1.2 (not rounding);
  // image 2 instance 6: no cam_t_m2c; image 0 instance 7: an obj_id not in the models.
  const Eigen::Matrix3d R02 = fx.poses[0].at(6).R, R24 = fx.poses[2].at(9).R;
  set_rotation(j["0"][2], -R02);
  set_rotation(j["2"][4], 1.2 * R24);
  j["2"][6].erase("cam_t_m2c");
  j["0"][7]["obj_id"] = 99;
  write(p, j.dump());

  const Dataset ds = read_bop(dir.str(), "test");
  ASSERT_EQ(ds.samples.size(), 3u);  // the other instances of those images still load
  expect_rotations(ds);
  EXPECT_EQ(ds.samples[0].instances.size(), 6u);
  EXPECT_EQ(ds.samples[0].bad_instances, 2);
  EXPECT_EQ(ds.samples[1].instances.size(), 7u);  // no object 5 in image 1
  EXPECT_EQ(ds.samples[2].instances.size(), 6u);
  EXPECT_EQ(ds.summary.instances_skipped, 4);
  EXPECT_EQ(ds.summary.images_skipped, 0);
  ASSERT_EQ(ds.summary.skipped.size(), 4u);
  const auto& m = ds.summary.skipped;
  for (const std::string& msg : m) EXPECT_TRUE(contains(msg, p.string())) << msg;
  EXPECT_TRUE(contains(m[0], "image 0 instance 2")) << m[0];
  EXPECT_TRUE(contains(m[0], "reflection")) << m[0];
  EXPECT_TRUE(contains(m[1], "image 0 instance 7")) << m[1];
  EXPECT_TRUE(contains(m[1], "obj_id 99")) << m[1];
  EXPECT_TRUE(contains(m[2], "image 2 instance 4")) << m[2];
  EXPECT_TRUE(contains(m[2], "not a rotation")) << m[2];
  EXPECT_TRUE(contains(m[3], "image 2 instance 6")) << m[3];
  EXPECT_TRUE(contains(m[3], "cam_t_m2c")) << m[3];
  // The objects of the skipped instances are the ones missing.
  for (const Instance& inst : ds.samples[2].instances) EXPECT_NE(inst.obj_id, 9);
  // The kept instances keep their masks' and visibilities' indices in the file.
  EXPECT_DOUBLE_EQ(ds.samples[0].instances[2].visib_fract, fx.visib[0].at(8));
  const std::string line = summary_line(ds);
  EXPECT_TRUE(contains(line, "4 instances skipped: ")) << line;
  EXPECT_TRUE(contains(line, "reflection")) << line;
  EXPECT_TRUE(contains(line, "(1 more)")) << line;
  EXPECT_GT(ds.summary.rotations_repaired, 0);  // the fixture's rounding to 8 decimals
  EXPECT_LT(ds.summary.max_rotation_error, 1e-6);
}

TEST(Bop, ImageWhoseOnlyInstanceIsBadIsSkipped) {
  TempDir dir;
  const auto poses = testing::write_marker_dataset(dir.str(), "train", 3, 32, 32, 5);
  const fs::path p = dir.path() / "train" / "000001" / "scene_gt.json";
  nlohmann::json j = read_json_file(p);
  Eigen::Matrix3d R = poses[1].R;
  R.col(2) *= -1;  // orthonormal, det -1
  set_rotation(j["1"][0], R);
  write(p, j.dump());
  const Dataset ds = read_bop(dir.str(), "train");
  ASSERT_EQ(ds.samples.size(), 2u);
  EXPECT_EQ(ds.samples[1].id, "train/000001/000002");
  EXPECT_EQ(ds.summary.instances_skipped, 1);
  EXPECT_EQ(ds.summary.images_skipped, 1);
  ASSERT_EQ(ds.summary.skipped.size(), 2u);
  EXPECT_TRUE(contains(ds.summary.skipped[0], "image 1 instance 0 cam_R_m2c"));
  EXPECT_TRUE(contains(ds.summary.skipped[0], "det = -1"));
  EXPECT_TRUE(contains(ds.summary.skipped[1], "no usable instance"));
  // Every image bad: the split is unusable, and the error says why.
  for (const char* key : {"0", "2"}) set_rotation(j[key][0], R);
  write(p, j.dump());
  expect_error([&] { read_bop(dir.str(), "train"); },
               {"no usable image", "scene_gt.json image 0 instance 0", "reflection"});
}

TEST(Bop, LmoLikeSplitLoadsForOneObject) {
  TempDir dir;
  const testing::LmoFixture fx = testing::write_lmo_like_dataset(dir.str(), 4, 64, 48, 9);
  const Dataset ds = read_bop(dir.str(), "test");
  ASSERT_EQ(ds.objects.size(), 8u);
  for (int id : fx.objects) {
    const ObjectInfo& o = ds.objects.at(id);
    EXPECT_EQ(o.symmetric, id == 10 || id == 11) << id;
    EXPECT_TRUE(fs::exists(o.model_path)) << id;
    EXPECT_GT(o.diameter, 0.05);
    EXPECT_LT(o.diameter, 0.3);  // mm converted to metres
  }
  ASSERT_EQ(ds.samples.size(), 4u);
  expect_rotations(ds);
  int with_5 = 0;
  for (size_t i = 0; i < ds.samples.size(); ++i) {
    const Sample& s = ds.samples[i];
    EXPECT_EQ(s.id, "test/000002/00000" + std::to_string(i));
    EXPECT_EQ(s.width, 64);
    EXPECT_EQ(s.height, 48);
    EXPECT_DOUBLE_EQ(s.K.fx, 572.4114);
    EXPECT_DOUBLE_EQ(s.K.cy, 242.04899);
    EXPECT_TRUE(fs::exists(s.image_path)) << s.image_path;
    EXPECT_EQ(fs::path(s.image_path).extension(), i % 2 ? ".jpg" : ".png");
    EXPECT_EQ(s.instances.size(), i == 1 ? 7u : 8u);
    for (const Instance& inst : s.instances) {
      const pose::Pose& truth = fx.poses[i].at(inst.obj_id);
      EXPECT_LT((inst.pose.R - truth.R).cwiseAbs().maxCoeff(), 1e-7);
      EXPECT_LT((inst.pose.t - truth.t).norm(), 1e-9);
      EXPECT_DOUBLE_EQ(inst.visib_fract, fx.visib[i].at(inst.obj_id));
      if (inst.obj_id == 5) ++with_5;
    }
  }
  EXPECT_EQ(with_5, 3);  // object 5 is in 3 of the 4 images
  EXPECT_TRUE(ds.summary.skipped.empty());
  // scene_gt_info.json is optional: without it every instance counts as fully visible.
  fs::remove(fx.scene / "scene_gt_info.json");
  const Dataset no_info = read_bop(dir.str(), "test");
  ASSERT_EQ(no_info.samples.size(), 4u);
  for (const Instance& inst : no_info.samples[0].instances) EXPECT_EQ(inst.visib_fract, 1.0);
  // Corrupt, it is an error naming it.
  write(fx.scene / "scene_gt_info.json", "{\"0\": [");
  expect_error([&] { read_bop(dir.str(), "test"); }, {"scene_gt_info.json", "not valid JSON"});
}

TEST(Bop, MissingImagesAreSkippedAndNamed) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 3, 32, 32, 3);
  const fs::path img = dir.path() / "train" / "000001" / "rgb" / "000001.png";
  fs::remove(img);
  const Dataset ds = read_bop(dir.str(), "train");
  ASSERT_EQ(ds.samples.size(), 2u);
  EXPECT_EQ(ds.summary.images_skipped, 1);
  ASSERT_EQ(ds.summary.skipped.size(), 1u);
  EXPECT_TRUE(contains(ds.summary.skipped[0], img.string())) << ds.summary.skipped[0];
  EXPECT_TRUE(contains(summary_line(ds), "1 image skipped: " + img.string()));
  // A whole scene's files missing: an error, or with skip_bad a skipped scene.
  fs::remove(dir.path() / "train" / "000001" / "scene_camera.json");
  expect_error([&] { read_bop(dir.str(), "train"); }, {"scene_camera.json", "missing"});
  ReadOptions opt;
  opt.skip_bad = true;
  const Dataset none = read_bop(dir.str(), "train", opt);
  EXPECT_TRUE(none.samples.empty());
  EXPECT_EQ(none.summary.scenes_skipped, 1);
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
  EXPECT_EQ(ds.summary.skipped.size(), 1u);
  EXPECT_EQ(ds.summary.images_skipped, 1);
}

TEST(Bop, NearestRotation) {
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  EXPECT_LT((nearest_rotation(I, 0.1, "x") - I).cwiseAbs().maxCoeff(), 1e-15);
  const Eigen::Matrix3d R = pose::so3_exp(Eigen::Vector3d(0.3, -1.1, 2.0));
  double err = 0;
  const Eigen::Matrix3d Q = nearest_rotation(testing::stretched(R, 0.00465, 0.002), 0.1, "x", &err);
  EXPECT_LT((Q - R).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_GT(err, 0.009);
  // Rejected: a reflection, a matrix far from orthogonal, a singular one, NaN.
  Eigen::Matrix3d F = I;
  F(2, 2) = -1;
  expect_error([&] { nearest_rotation(F, 0.1, "where"); }, {"where", "reflection"});
  expect_error([&] { nearest_rotation(1.1 * R, 0.1, "where"); }, {"where", "not a rotation"});
  EXPECT_NO_THROW(nearest_rotation(1.04 * R, 0.1, "where"));  // max |R^T R - I| 0.08
  Eigen::Matrix3d Z = R;
  Z.col(1).setZero();
  expect_error([&] { nearest_rotation(Z, 0.1, "where"); }, {"singular"});
  Z = R;
  Z(1, 2) = std::nan("");
  expect_error([&] { nearest_rotation(Z, 0.1, "where"); }, {"non-finite"});
  // The limit is an option.
  ReadOptions opt;
  opt.max_rotation_error = 1e-3;
  ReadSummary sum;
  EXPECT_THROW(repair_rotation(testing::rounded(R, 2), opt, "x", sum), DataError);
  EXPECT_NO_THROW(repair_rotation(testing::rounded(R, 5), opt, "x", sum));
  EXPECT_EQ(sum.rotations_repaired, 1);
}

}  // namespace
}  // namespace cullnet::data
