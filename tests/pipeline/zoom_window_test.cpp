#include "pipeline/zoom_window.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <random>

#include "pipeline/kpn_proposer.h"
#include "pipeline/pose_estimator.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

Eigen::Matrix2Xd box_keypoints(double u0, double v0, double u1, double v1) {
  Eigen::Matrix2Xd kp(2, 3);
  kp << u0, u1, 0.5 * (u0 + u1), v0, v1, 0.5 * (v0 + v1);
  return kp;
}

TEST(ZoomWindow, CentresTheBoxAtItsShareAndKeepsTheAspectRatio) {
  ZoomOptions o;
  o.fill = 0.5;
  ImageWindow w;
  // A 64 x 30 px box (centres 100..164, 50..80) in a 320 x 240 image: its width is the
  // larger share (0.2 against 0.125), so the window is 0.4 of the image on each side.
  ASSERT_TRUE(zoom_window(box_keypoints(100, 50, 164, 80), 320, 240, o, &w));
  EXPECT_NEAR(w.width, 128, 1e-9);
  EXPECT_NEAR(w.height, 96, 1e-9);
  EXPECT_NEAR(w.x0 + 0.5 * w.width, 132.5, 1e-9);  // the box's centre, in pixel edges
  EXPECT_NEAR(w.y0 + 0.5 * w.height, 65.5, 1e-9);
  // A tall box: the height decides.
  ASSERT_TRUE(zoom_window(box_keypoints(10, 10, 20, 70), 320, 240, o, &w));
  EXPECT_NEAR(w.height, 120, 1e-9);
  EXPECT_NEAR(w.width, 160, 1e-9);
}

TEST(ZoomWindow, ClampsTheZoomAndSkipsWhatNeedsNone) {
  ZoomOptions o;
  o.fill = 0.5;
  o.max_zoom = 4;
  ImageWindow w;
  // Collapsed keypoints: at most 4x.
  ASSERT_TRUE(zoom_window(box_keypoints(50, 50, 50.5, 50.5), 320, 240, o, &w));
  EXPECT_NEAR(w.width, 80, 1e-9);
  EXPECT_NEAR(w.height, 60, 1e-9);
  // A box that takes half the image already: no window.
  EXPECT_FALSE(zoom_window(box_keypoints(0, 0, 160, 20), 320, 240, o, &w));
  EXPECT_FALSE(zoom_window(box_keypoints(0, 0, 400, 20), 320, 240, o, &w));
  // Off, or keypoints that are not finite.
  ZoomOptions off;
  off.fill = 0;
  EXPECT_FALSE(zoom_window(box_keypoints(100, 50, 164, 80), 320, 240, off, &w));
  EXPECT_FALSE(zoom_window(box_keypoints(100, std::nan(""), 164, 80), 320, 240, o, &w));
  // The automatic share must be resolved (from the KPN file) before a window is made.
  EXPECT_THROW(zoom_window(box_keypoints(100, 50, 164, 80), 320, 240, ZoomOptions{}, &w),
               std::invalid_argument);
}

TEST(ZoomWindow, BadOptionsNameTheValue) {
  ImageWindow w;
  ZoomOptions o;
  o.fill = 1.5;
  try {
    zoom_window(box_keypoints(0, 0, 1, 1), 8, 8, o, &w);
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("1.5"), std::string::npos) << e.what();
  }
  o.fill = 0.5;
  o.max_zoom = 0.5;
  EXPECT_THROW(check_zoom_options(o), std::invalid_argument);
  o.max_zoom = std::numeric_limits<double>::infinity();
  EXPECT_THROW(check_zoom_options(o), std::invalid_argument);
  o.max_zoom = 4;
  for (int passes : {0, 9}) {
    o.passes = passes;
    try {
      check_zoom_options(o);
      FAIL() << "no throw for " << passes << " passes";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(
          std::string(e.what()).find("passes must be in [1, 8], got " + std::to_string(passes)),
          std::string::npos)
          << e.what();
    }
  }
}

class ZoomPass : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = test::scratch_dir("zoom");
    ds_ = test::make_tiny_dataset(root_ + "/data", {{"test", 1}}, 80, 64, 7);
    nn::models::KpnConfig kc;
    kc.input_size = 64, kc.width = 1.0 / 32, kc.classes = 1;
    nn::models::KeypointProposalNet kpn(kc);
    kpn.init(3);
    nn::models::save_network(root_ + "/kpn.cnt", kpn);
    nn::models::save_network(root_ + "/kpn_zoom.cnt", kpn, {{"zoom_fill", "0.3"}});
    nn::models::save_network(root_ + "/kpn_zoom_bad.cnt", kpn, {{"zoom_fill", "1.7"}});
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }
  static render::Image image() {
    return render::load_image(root_ + "/data/test/000000/rgb/000000.png");
  }
  static Eigen::Matrix3Xd model_keypoints() { return pose::compute_model_info(ds_.mesh).keypoints; }
  static std::string root_;
  static test::TinyDataset ds_;
};
std::string ZoomPass::root_;
test::TinyDataset ZoomPass::ds_;

// The window's hypotheses are the first pass's cells, their keypoints moved by `shift`.
void expect_same_cells_moved(const std::vector<PoseHypothesis>& first,
                             const std::vector<PoseHypothesis>& win, const Eigen::Vector2d& shift) {
  ASSERT_EQ(win.size(), first.size());
  for (size_t i = 0; i < first.size(); ++i) {
    EXPECT_FALSE(first[i].zoomed);
    EXPECT_TRUE(win[i].zoomed);
    EXPECT_EQ(win[i].scale, first[i].scale);
    EXPECT_EQ(win[i].row, first[i].row);
    EXPECT_EQ(win[i].col, first[i].col);
    EXPECT_NEAR(win[i].kpn_confidence, first[i].kpn_confidence, 1e-6);
    const Eigen::Matrix2Xd moved = first[i].keypoints.colwise() + shift;
    EXPECT_LT((win[i].keypoints - moved).cwiseAbs().maxCoeff(), 1e-3);
  }
}

// The whole image as the window is the first pass: the same cells, the same keypoints.
TEST_F(ZoomPass, TheWholeImageAsTheWindowIsTheFirstPass) {
  KpnProposer kpn(root_ + "/kpn.cnt");
  const render::Image img = image();
  const Eigen::Matrix3Xd X = model_keypoints();
  kpn.run(img);
  const std::vector<PoseHypothesis> first = kpn.hypotheses(ds_.K, 6, 0, X, false);
  ASSERT_EQ(first.size(), 6u);
  expect_same_cells_moved(
      first, kpn.window_hypotheses(img, ImageWindow{0, 0, 80, 64}, ds_.K, 6, 0, X, false),
      Eigen::Vector2d::Zero());
  // The window's forward left the first pass's outputs in place.
  const std::vector<PoseHypothesis> again = kpn.hypotheses(ds_.K, 6, 0, X, false);
  for (size_t i = 0; i < first.size(); ++i) EXPECT_EQ(again[i].keypoints, first[i].keypoints);
}

// The image placed at (ox, oy) in a larger grey canvas, and the window over it: the same
// keypoints, moved by (ox, oy) -- the window's offset maps back to image pixels.
TEST_F(ZoomPass, AWindowsOffsetMovesTheKeypoints) {
  KpnProposer kpn(root_ + "/kpn.cnt");
  const render::Image img = image();
  const Eigen::Matrix3Xd X = model_keypoints();
  kpn.run(img);
  const std::vector<PoseHypothesis> first = kpn.hypotheses(ds_.K, 4, 0, X, false);
  const int ox = 37, oy = 21;
  render::Image canvas(200, 150, 3);
  std::fill(canvas.data.begin(), canvas.data.end(), uint8_t{127});
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x)
      for (int c = 0; c < 3; ++c)
        canvas.data[static_cast<size_t>(((y + oy) * canvas.width + x + ox) * 3 + c)] =
            img.data[static_cast<size_t>((y * img.width + x) * 3 + c)];
  expect_same_cells_moved(
      first, kpn.window_hypotheses(canvas, ImageWindow{ox, oy, 80, 64}, ds_.K, 4, 0, X, false),
      Eigen::Vector2d(ox, oy));
}

TEST_F(ZoomPass, ABadWindowIsNamed) {
  KpnProposer kpn(root_ + "/kpn.cnt");
  const render::Image img = image();
  EXPECT_THROW(
      kpn.window_hypotheses(img, ImageWindow{0, 0, 0, 10}, ds_.K, 6, 0, model_keypoints(), false),
      std::invalid_argument);
  EXPECT_THROW(kpn.window_hypotheses(render::Image(8, 8, 1), ImageWindow{0, 0, 8, 8}, ds_.K, 6, 0,
                                     model_keypoints(), false),
               std::invalid_argument);
}

// The automatic share is the KPN file's `zoom_fill`; a file without it runs no zoom pass,
// and one with a share outside (0, 1] is refused, naming the file.
TEST_F(ZoomPass, AutoTakesTheShareTheKpnFileRecords) {
  const std::string mesh = data::bop_model_path(root_ + "/data", 1);
  PoseEstimatorOptions o;
  o.mesh_scale = 0.001;
  o.use_cullnet = false;
  ASSERT_EQ(o.zoom.fill, kZoomAuto);  // the default
  EXPECT_DOUBLE_EQ(PoseEstimator(root_ + "/kpn_zoom.cnt", "", mesh, o).options().zoom.fill, 0.3);
  EXPECT_EQ(PoseEstimator(root_ + "/kpn.cnt", "", mesh, o).options().zoom.fill, 0);
  o.zoom.fill = 0.4;  // given: the file's share does not override it
  EXPECT_DOUBLE_EQ(PoseEstimator(root_ + "/kpn_zoom.cnt", "", mesh, o).options().zoom.fill, 0.4);
  try {
    KpnProposer bad(root_ + "/kpn_zoom_bad.cnt");
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("kpn_zoom_bad.cnt"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("1.7"), std::string::npos) << e.what();
  }
  o.zoom.fill = -0.5;
  EXPECT_THROW(PoseEstimator(root_ + "/kpn.cnt", "", mesh, o), std::invalid_argument);
}

// A 10 cm cube facing the camera at depth z: its near face (at z - 5 cm) spans
// 2 f 0.05 / (z - 0.05) pixels, so in a 100 x 50 image with f = 100 the height's share is
// 0.2 / (z - 0.05). Three images at 0.5, 1 and 2 m: the median is the 1 m one's.
TEST(MedianBoxShare, IsTheMedianInstancesShareOfTheImage) {
  data::Dataset ds;
  data::ObjectInfo cube;
  cube.id = 1;
  cube.min = Eigen::Vector3d::Constant(-0.05);
  cube.size = Eigen::Vector3d::Constant(0.1);
  ds.objects[1] = cube;
  for (double z : {2.0, 0.5, 1.0}) {
    data::Sample s;
    s.width = 100, s.height = 50;
    s.K = pose::Intrinsics{100, 100, 50, 25};
    data::Instance inst;
    inst.obj_id = 1;
    inst.pose.R = Eigen::Matrix3d::Identity();
    inst.pose.t = Eigen::Vector3d(0, 0, z);
    s.instances.push_back(inst);
    ds.samples.push_back(s);
  }
  ds.samples.push_back(data::Sample{});  // an image without the object counts for nothing
  EXPECT_NEAR(median_box_share(ds), 0.2 / 0.95, 1e-9);
  EXPECT_EQ(median_box_share(data::Dataset{}), 0);
}

TEST(ParseZoomFill, AutoOffOrAShare) {
  EXPECT_EQ(parse_zoom_fill("auto"), kZoomAuto);
  EXPECT_EQ(parse_zoom_fill("off"), 0);
  EXPECT_EQ(parse_zoom_fill("0"), 0);
  EXPECT_DOUBLE_EQ(parse_zoom_fill("0.28"), 0.28);
  for (const char* bad : {"", "1.5", "-0.2", "0.3x", "on"}) {
    try {
      parse_zoom_fill(bad);
      ADD_FAILURE() << "no throw for '" << bad << "'";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(std::string("'") + bad + "'"), std::string::npos)
          << e.what();
    }
  }
}

}  // namespace
}  // namespace cullnet::pipeline
