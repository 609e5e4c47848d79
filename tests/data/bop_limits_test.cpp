// read_bop's limits on what the files declare (data/bop.h, docs/robustness.md): one test
// per limit, each refused with a message naming the file, the value and the limit.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/bop.h"
#include "data_test_util.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;
using testing::TempDir;

std::string error_of(const std::string& root) {
  try {
    read_bop(root, "train");
  } catch (const DataError& e) {
    return e.what();
  }
  return "(no exception)";
}

nlohmann::json read_json(const fs::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

void write_json(const fs::path& p, const nlohmann::json& j) {
  std::ofstream(p) << j.dump();
}

bool contains(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

// A sparse file: refused from its size, never read (reading 300 MB would take seconds).
TEST(BopLimits, JsonFileSize) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 1, 16, 12, 1);
  const fs::path gt = dir.path() / "train" / "000001" / "scene_gt.json";
  fs::resize_file(gt, kMaxJsonBytes + 1);
  const std::string e = error_of(dir.str());
  EXPECT_TRUE(contains(e, gt.string() + ": 268435457 bytes, beyond the limit of 268435456")) << e;
}

TEST(BopLimits, CameraImageSize) {
  for (const char* key : {"width", "height"}) {
    for (double value : {16385.0, 1e300, 0.0, 640.5}) {
      TempDir dir;
      testing::write_marker_dataset(dir.str(), "train", 1, 16, 12, 1);
      const fs::path cam = dir.path() / "camera.json";
      nlohmann::json j = read_json(cam);
      j[key] = value;
      write_json(cam, j);
      const std::string e = error_of(dir.str());
      EXPECT_TRUE(contains(e, cam.string() + ": \"" + key + "\" = ")) << e;
      EXPECT_TRUE(contains(e, "is not an integer in 1..16384")) << e;
    }
  }
}

// An obj_id beyond int (UB when cast) or the six digits of BOP's names: the instance is
// skipped and reported, the image with it.
TEST(BopLimits, ObjectIds) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 2, 16, 12, 1);
  const fs::path gt = dir.path() / "train" / "000001" / "scene_gt.json";
  nlohmann::json j = read_json(gt);
  j["0"][0]["obj_id"] = 1e10;
  write_json(gt, j);
  const Dataset ds = read_bop(dir.str(), "train");
  EXPECT_EQ(ds.samples.size(), 1u);
  ASSERT_FALSE(ds.summary.skipped.empty());
  EXPECT_TRUE(contains(ds.summary.skipped[0],
                       "\"obj_id\" = 10000000000.0 is not an integer in "
                       "0..999999"))
      << ds.summary.skipped[0];
}

TEST(BopLimits, ImageIds) {
  TempDir dir;
  testing::write_marker_dataset(dir.str(), "train", 1, 16, 12, 1);
  const fs::path gt = dir.path() / "train" / "000001" / "scene_gt.json";
  nlohmann::json j = read_json(gt);
  j["1000000"] = j["0"];
  write_json(gt, j);
  std::string e = error_of(dir.str());
  EXPECT_TRUE(contains(e, gt.string() + ": key \"1000000\" is not an id in 0..999999")) << e;
  // Digits only, and one spelling per id.
  j.erase("1000000");
  j["+1"] = j["0"];
  write_json(gt, j);
  e = error_of(dir.str());
  EXPECT_TRUE(contains(e, gt.string() + ": key \"+1\" is not an id")) << e;
  j.erase("+1");
  j["00"] = j["0"];
  write_json(gt, j);
  e = error_of(dir.str());
  EXPECT_TRUE(contains(e, gt.string() + ": keys \"0\" and \"00\" are the same id")) << e;
}

}  // namespace
}  // namespace cullnet::data
