#include "data/linemod.h"

#include <gtest/gtest.h>

#include <Eigen/LU>
#include <filesystem>
#include <fstream>

#include "data/bop_writer.h"
#include "data_test_util.h"
#include "pose/keypoints.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;
using testing::TempDir;

// An axis-aligned box mesh from lo to hi (metres), 8 vertices, 12 triangles.
pose::Mesh box_mesh(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  pose::Mesh m;
  m.vertices.resize(3, 8);
  for (int j = 0; j < 8; ++j)
    m.vertices.col(j) << ((j & 4) ? hi.x() : lo.x()), ((j & 2) ? hi.y() : lo.y()),
        ((j & 1) ? hi.z() : lo.z());
  m.triangles.resize(3, 12);
  m.triangles << 0, 0, 4, 4, 0, 0, 2, 2, 0, 0, 1, 1,  //
      1, 3, 6, 7, 4, 5, 3, 7, 2, 6, 5, 7,             //
      3, 2, 7, 5, 5, 1, 7, 6, 6, 4, 7, 3;
  return m;
}

const Eigen::Vector3d kLo(-0.03, -0.05, -0.01), kHi(0.05, 0.02, 0.06);  // origin off-centre

// Writes <root>/ape/ with n images: JPEGImages, labels (single-shot pose order), masks
// named like single-shot pose (0000.png for 000000.jpg), train.txt, ape.ply in metres.
std::vector<pose::Pose> write_linemod(const fs::path& root, int n) {
  const fs::path dir = root / "ape";
  fs::create_directories(dir / "JPEGImages");
  fs::create_directories(dir / "labels");
  fs::create_directories(dir / "mask");
  write_ply((dir / "ape.ply").string(), box_mesh(kLo, kHi), 1.0);
  const LinemodOptions opt;
  const Eigen::Matrix3Xd X = pose::singleshotpose_keypoints(kLo, kHi);
  Rng rng(4);
  std::vector<pose::Pose> poses;
  std::ofstream list(dir / "train.txt");
  for (int i = 0; i < n; ++i) {
    const pose::Pose p = testing::random_pose(rng, 640, 480, opt.K);
    const Eigen::Matrix2Xd uv = pose::project(opt.K, p, X);
    char stem[16];
    std::snprintf(stem, sizeof stem, "%06d", i);
    std::ofstream label(dir / "labels" / (std::string(stem) + ".txt"));
    label << 0;
    for (int k = 0; k < 9; ++k) label << ' ' << uv(0, k) / 640 << ' ' << uv(1, k) / 480;
    label << " 0.1 0.1\n";
    render::save_image((dir / "JPEGImages" / (std::string(stem) + ".jpg")).string(),
                       render::Image(640, 480, 3, 100));
    render::save_image((dir / "mask" / (std::string(stem).substr(2) + ".png")).string(),
                       render::Image(640, 480, 1, 255));
    list << "LINEMOD/ape/JPEGImages/" << stem << ".jpg\n";
    poses.push_back(p);
  }
  return poses;
}

TEST(Linemod, PoseFromLabelsByPnP) {
  TempDir dir;
  const auto poses = write_linemod(dir.path(), 4);
  const Dataset ds = read_linemod(dir.str(), "ape", "train");
  ASSERT_EQ(ds.samples.size(), 4u);
  const ObjectInfo& o = ds.objects.at(1);  // "ape" is BOP LINEMOD object 1
  EXPECT_LT((o.min - kLo).norm(), 1e-6);
  EXPECT_LT((o.min + o.size - kHi).norm(), 1e-6);
  EXPECT_FALSE(o.symmetric);
  for (size_t i = 0; i < poses.size(); ++i) {
    const Sample& s = ds.samples[i];
    EXPECT_DOUBLE_EQ(s.K.fx, 572.4114);
    EXPECT_EQ(s.width, 640);
    const Instance& inst = s.instances[0];
    // Labels are written with ~6 significant digits: pose to about 1e-4.
    EXPECT_LT((inst.pose.R - poses[i].R).cwiseAbs().maxCoeff(), 2e-3) << i;
    EXPECT_LT((inst.pose.t - poses[i].t).norm(), 2e-3) << i;
    EXPECT_LT(
        (inst.pose.R.transpose() * inst.pose.R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff(),
        1e-12)
        << i;
    EXPECT_NEAR(inst.pose.R.determinant(), 1.0, 1e-12) << i;
    EXPECT_NE(inst.mask_path.find("mask"), std::string::npos);
    EXPECT_EQ(fs::path(inst.mask_path).filename().string().size(), 8u);  // 0000.png
    // Converted keypoints (box centre first) match our keypoints projected by the pose.
    const Eigen::Matrix2Xd ours = pose::project(s.K, poses[i], bbox_keypoints(o));
    EXPECT_LT((inst.keypoints_2d - ours).cwiseAbs().maxCoeff(), 0.05) << i;
  }
  EXPECT_TRUE(ds.summary.skipped.empty());
}

bool contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

TEST(Linemod, BadLabelsAndMissingImagesAreSkippedAndReported) {
  TempDir dir;
  write_linemod(dir.path(), 4);
  const fs::path obj = dir.path() / "ape";
  std::ofstream(obj / "labels" / "000001.txt") << "0 0.5 0.5 0.1\n";
  // Points that are no projection of the box: rejected by the reprojection check.
  std::ofstream out(obj / "labels" / "000002.txt");
  out << "0";
  Rng rng(1);
  for (int k = 0; k < 9; ++k) out << ' ' << rng.uniform(0.2, 0.8) << ' ' << rng.uniform(0.2, 0.8);
  out << " 0.1 0.1\n";
  out.close();
  fs::remove(obj / "JPEGImages" / "000003.jpg");

  const Dataset ds = read_linemod(dir.str(), "ape", "train");
  ASSERT_EQ(ds.samples.size(), 1u);  // the good image still loads
  EXPECT_EQ(ds.samples[0].id, "ape/000000");
  EXPECT_EQ(ds.summary.reader, "read_linemod");
  EXPECT_EQ(ds.summary.images_skipped, 3);
  EXPECT_EQ(ds.summary.instances_skipped, 2);
  ASSERT_EQ(ds.summary.skipped.size(), 3u);
  const auto& m = ds.summary.skipped;
  EXPECT_TRUE(contains(m[0], "000001.txt") && contains(m[0], "21 numbers")) << m[0];
  EXPECT_TRUE(contains(m[1], "000002.txt") && contains(m[1], "reprojection")) << m[1];
  EXPECT_TRUE(contains(m[2], "train.txt line 4") && contains(m[2], "000003.jpg")) << m[2];
  const std::string line = summary_line(ds);
  EXPECT_TRUE(contains(line,
                       "read_linemod: 1 images, 1 instances; 3 images skipped, "
                       "2 instances skipped: "))
      << line;

  // Nothing usable: an error naming the list and the first problem; with skip_bad, empty.
  fs::remove(obj / "JPEGImages" / "000000.jpg");
  try {
    read_linemod(dir.str(), "ape", "train");
    FAIL() << "expected an error";
  } catch (const DataError& e) {
    EXPECT_TRUE(contains(e.what(), "train.txt: no usable image")) << e.what();
    EXPECT_TRUE(contains(e.what(), "000000.jpg")) << e.what();
  }
  LinemodOptions opt;
  opt.read.skip_bad = true;
  EXPECT_TRUE(read_linemod(dir.str(), "ape", "train", opt).samples.empty());
}

// Limit: a label file is read up to its 22nd number (a huge one is refused unread) and
// up to 64 characters a token.
TEST(Linemod, OverlongLabelsAreRefusedUnread) {
  TempDir dir;
  write_linemod(dir.path(), 3);
  const fs::path labels = dir.path() / "ape" / "labels";
  {
    std::ofstream out(labels / "000001.txt");
    for (int i = 0; i < 200000; ++i) out << "0.5 ";
  }
  std::ofstream(labels / "000002.txt") << "0 " << std::string(65, '1') << "\n";
  const Dataset ds = read_linemod(dir.str(), "ape", "train");
  ASSERT_EQ(ds.summary.skipped.size(), 2u);
  const auto& m = ds.summary.skipped;
  EXPECT_TRUE(contains(m[0], "000001.txt: expected 21 numbers") && contains(m[0], "got more"))
      << m[0];
  EXPECT_TRUE(contains(m[1], "000002.txt: a token of more than 64 characters")) << m[1];
}

// fuzz_linemod's finding (tests/fuzz/regressions/linemod/): a list line longer than any
// file name is a missing image, reported with its line, not a filesystem_error.
TEST(Linemod, ListLinesLongerThanAFileNameAreMissingImages) {
  TempDir dir;
  write_linemod(dir.path(), 1);
  std::ofstream(dir.path() / "ape" / "train.txt", std::ios::app) << std::string(300, '7') << "\n";
  const Dataset ds = read_linemod(dir.str(), "ape", "train");
  EXPECT_EQ(ds.samples.size(), 1u);
  ASSERT_EQ(ds.summary.skipped.size(), 1u);
  EXPECT_TRUE(contains(ds.summary.skipped[0], "train.txt line 2: missing image"))
      << ds.summary.skipped[0];
}

TEST(Linemod, MissingFilesAreNamed) {
  TempDir dir;
  EXPECT_THROW(read_linemod(dir.str(), "ape", "train"), DataError);
  write_linemod(dir.path(), 1);
  fs::remove(dir.path() / "ape" / "ape.ply");
  try {
    read_linemod(dir.str(), "ape", "train");
    FAIL();
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("ape.ply"), std::string::npos);
  }
  EXPECT_EQ(linemod_object_id("eggbox"), 10);
  EXPECT_EQ(linemod_object_id("nothing"), 0);
}

}  // namespace
}  // namespace cullnet::data
