#include "pipeline/pose_estimator.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <thread>

#include "data/bop.h"
#include "nn/models/network_file.h"
#include "pipeline/bop_csv.h"
#include "pipeline/infer.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

class Estimator : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = test::scratch_dir("estimator");
    ds_ = test::make_tiny_dataset(root_ + "/data", {{"test", 2}}, 80, 64, 5);
    nn::models::KpnConfig kc;
    kc.input_size = 64, kc.width = 1.0 / 32, kc.classes = 1;
    nn::models::KeypointProposalNet kpn(kc);
    kpn.init(1);
    nn::models::save_network(root_ + "/kpn.cnt", kpn);
    nn::models::CullNetConfig cc;
    cc.input_size = 32, cc.width = 1.0 / 32;
    nn::models::CullNetResNet cull(cc);
    cull.init(2);
    nn::models::save_network(root_ + "/cull.cnt", cull);
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }
  static std::string image(int i) {
    return root_ + "/data/test/000000/rgb/00000" + std::to_string(i) + ".png";
  }
  static std::string mesh() { return data::bop_model_path(root_ + "/data", 1); }
  static PoseEstimatorOptions opts() {
    PoseEstimatorOptions o;
    o.mesh_scale = 0.001;
    return o;
  }
  static std::string root_;
  static test::TinyDataset ds_;
};
std::string Estimator::root_;
test::TinyDataset Estimator::ds_;

TEST_F(Estimator, RanksKHypothesesByCullNet) {
  PoseEstimator est(root_ + "/kpn.cnt", root_ + "/cull.cnt", mesh(), opts());
  const render::Image img = render::load_image(image(0));
  const PoseEstimate e = est.estimate(img, ds_.K);
  ASSERT_EQ(e.hypotheses.size(), 6u);
  for (size_t i = 0; i < e.hypotheses.size(); ++i) {
    const auto& h = e.hypotheses[i];
    EXPECT_GE(h.kpn_confidence, 0);
    EXPECT_LE(h.kpn_confidence, 1);
    EXPECT_EQ(h.keypoints.cols(), 9);
    if (!h.valid) continue;
    EXPECT_TRUE(std::isfinite(h.cullnet_confidence));
    if (i > 0 && e.hypotheses[i - 1].valid) {
      EXPECT_GE(e.hypotheses[i - 1].cullnet_confidence, h.cullnet_confidence);
    }
  }
  EXPECT_GT(e.timings.kpn, 0);
  EXPECT_GE(e.timings.total, e.timings.kpn);
  EXPECT_NEAR(est.object_diameter(), std::sqrt(0.06 * 0.06 + 0.05 * 0.05 + 0.04 * 0.04), 1e-9);
}

TEST_F(Estimator, WithoutCullNetRanksByKpnConfidence) {
  PoseEstimatorOptions o = opts();
  o.use_cullnet = false;
  o.k = 4;
  PoseEstimator est(root_ + "/kpn.cnt", "", mesh(), o);
  const PoseEstimate e = est.estimate(render::load_image(image(1)), ds_.K);
  ASSERT_EQ(e.hypotheses.size(), 4u);
  for (size_t i = 1; i < e.hypotheses.size(); ++i)
    if (e.hypotheses[i].valid && e.hypotheses[i - 1].valid) {
      EXPECT_GE(e.hypotheses[i - 1].kpn_confidence, e.hypotheses[i].kpn_confidence);
    }
  EXPECT_TRUE(std::isnan(e.hypotheses[0].cullnet_confidence));
}

TEST_F(Estimator, SeparateInstancesRunConcurrently) {
  const render::Image img = render::load_image(image(0));
  PoseEstimate ref =
      PoseEstimator(root_ + "/kpn.cnt", root_ + "/cull.cnt", mesh(), opts()).estimate(img, ds_.K);
  std::vector<PoseEstimate> got(2);
  std::vector<std::thread> threads;
  for (int t = 0; t < 2; ++t)
    threads.emplace_back([&, t] {
      PoseEstimator est(root_ + "/kpn.cnt", root_ + "/cull.cnt", mesh(), opts());
      for (int rep = 0; rep < 2; ++rep) got[static_cast<size_t>(t)] = est.estimate(img, ds_.K);
    });
  for (auto& th : threads) th.join();
  for (const auto& g : got) {
    ASSERT_EQ(g.hypotheses.size(), ref.hypotheses.size());
    for (size_t i = 0; i < g.hypotheses.size(); ++i) {
      EXPECT_EQ(g.hypotheses[i].kpn_confidence, ref.hypotheses[i].kpn_confidence);
      EXPECT_EQ(g.hypotheses[i].pose.t, ref.hypotheses[i].pose.t);
    }
  }
}

TEST_F(Estimator, BadInput) {
  EXPECT_ANY_THROW(PoseEstimator(root_ + "/missing.cnt", root_ + "/cull.cnt", mesh(), opts()));
  // The two weight files swapped: each names the network it holds.
  EXPECT_THROW(PoseEstimator(root_ + "/cull.cnt", root_ + "/kpn.cnt", mesh(), opts()),
               std::invalid_argument);
  PoseEstimator est(root_ + "/kpn.cnt", root_ + "/cull.cnt", mesh(), opts());
  EXPECT_THROW(est.estimate(render::Image(), ds_.K), std::invalid_argument);
  EXPECT_THROW(est.estimate(render::Image(8, 8, 1), ds_.K), std::invalid_argument);
  EXPECT_THROW(est.estimate(render::Image(8, 8, 3), pose::Intrinsics{0, 1, 0, 0}),
               std::invalid_argument);
}

TEST(BopIdsOfPath, BopLayoutOrTheImagesIndex) {
  EXPECT_EQ(bop_ids_of_path("d/test/000048/rgb/001234.png", 5), std::make_pair(48, 1234));
  EXPECT_EQ(bop_ids_of_path("000002/rgb/000000.jpg", 5), std::make_pair(2, 0));
  // Not BOP's layout: scene 0, the index.
  EXPECT_EQ(bop_ids_of_path("photos/000048/img/001234.png", 5), std::make_pair(0, 5));
  EXPECT_EQ(bop_ids_of_path("d/test/scene/rgb/001234.png", 3), std::make_pair(0, 3));
  EXPECT_EQ(bop_ids_of_path("d/000001/rgb/frame.png", 3), std::make_pair(0, 3));
  EXPECT_EQ(bop_ids_of_path("d/000001/rgb/1234567.png", 3), std::make_pair(0, 3));
  EXPECT_EQ(bop_ids_of_path("cat.png", 0), std::make_pair(0, 0));
}

TEST(ParseIntrinsics, GoodAndBad) {
  const pose::Intrinsics K = parse_intrinsics("572.4,573.5,325.2,242.0");
  EXPECT_DOUBLE_EQ(K.fx, 572.4);
  EXPECT_DOUBLE_EQ(K.cy, 242.0);
  for (const char* bad : {"", "1,2,3", "1,2,3,4,5", "a,2,3,4", "1,2,3,4x", "-1,2,3,4", "1,nan,3,4"})
    EXPECT_THROW(parse_intrinsics(bad), std::invalid_argument) << bad;
}

TEST_F(Estimator, InferWritesJsonAndOverlaysAndNamesMissingImages) {
  InferOptions o;
  o.kpn = root_ + "/kpn.cnt";
  ObjectModel obj;
  obj.mesh_path = mesh();
  obj.mesh_scale = 0.001;
  obj.cullnet_weights = root_ + "/cull.cnt";
  o.objects = {obj};
  o.camera = "96,96,39.5,31.5";
  o.images = {image(0), image(1)};
  o.overlay_dir = root_ + "/overlays";
  o.out_dir = root_ + "/json";
  const auto all = run_infer(o);
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0]["candidates"].size(), 6u);
  EXPECT_TRUE(all[0].contains("timings_ms"));
  EXPECT_TRUE(fs::exists(root_ + "/overlays/000001.png"));
  std::ifstream in(root_ + "/json/000000.json");
  const auto j = nlohmann::json::parse(in);
  EXPECT_EQ(j["image"], image(0));
  if (j["found"].get<bool>()) {
    EXPECT_EQ(j["pose"]["R"].size(), 3u);
    EXPECT_EQ(j["pose"]["t"].size(), 3u);
  }
  // --csv: one BOP results line per pose made (found or not), ids from the images' BOP paths.
  o.csv = root_ + "/results.csv";
  o.objects[0].obj_id = 7;
  const auto again = run_infer(o);
  const std::vector<BopEstimate> bop = read_bop_csv(o.csv);
  size_t found = 0;
  for (const auto& j : again) found += j.contains("pose") ? 1 : 0;
  ASSERT_EQ(bop.size(), found);
  for (const BopEstimate& b : bop) {
    EXPECT_EQ(b.obj_id, 7);
    EXPECT_EQ(bop_ids_of_path(o.images[static_cast<size_t>(b.im_id)], -1),
              std::make_pair(b.scene_id, b.im_id));
    EXPECT_GE(b.time, 0);
  }
  o.csv.clear();
  o.images = {image(0), root_ + "/no-such.png"};
  try {
    run_infer(o);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("no-such.png"), std::string::npos);
  }
  o.images = {image(0)};
  o.camera = "96,96,39.5";
  EXPECT_THROW(run_infer(o), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pipeline
