#include "pipeline/train_kpn.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "nn/io/tensor_file.h"
#include "pipeline/checkpoint.h"
#include "pipeline/kpn_proposer.h"
#include "pipeline/zoom_window.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

class TrainKpn : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = test::scratch_dir("train_kpn");
    test::make_tiny_dataset(root_ + "/data", {{"train", 4}}, 64, 64, 3);
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }

  static KpnTrainOptions base(const std::string& out) {
    KpnTrainOptions o;
    o.dataset = root_ + "/data";
    o.out_dir = root_ + "/" + out;
    o.width = 1.0 / 32;
    o.input_size = 64;
    o.batch_size = 2;
    o.epochs_stage1 = 2;
    o.epochs_stage2 = 2;
    o.lr = 1e-2;
    o.workers = 1;
    o.progress = false;
    o.checkpoint_every = 3;
    return o;
  }
  static std::string root_;
};
std::string TrainKpn::root_;

std::vector<nlohmann::json> read_log(const std::string& path) {
  std::ifstream in(path);
  std::vector<nlohmann::json> rows;
  std::string line;
  while (std::getline(in, line)) rows.push_back(nlohmann::json::parse(line));
  return rows;
}

TEST_F(TrainKpn, KeypointLossFallsAndFilesAreWritten) {
  KpnTrainOptions o = base("falls");
  o.batch_size = 4;  // the whole set: every step sees the same images
  o.augment = false;
  o.epochs_stage1 = 12;
  o.epochs_stage2 = 0;
  const KpnTrainResult r = train_kpn(o);
  ASSERT_EQ(r.losses.size(), 12u);
  EXPECT_TRUE(r.finished);
  EXPECT_LT(r.losses.back().keypoints, 0.7 * r.losses.front().keypoints);
  EXPECT_TRUE(fs::exists(r.weights_path));
  EXPECT_TRUE(fs::exists(o.out_dir + "/kpn_checkpoint.cnt"));
  const auto log = read_log(o.out_dir + "/kpn_log.jsonl");
  ASSERT_EQ(log.size(), 12u);
  EXPECT_EQ(log[11]["iteration"], 12);
  EXPECT_DOUBLE_EQ(log[0]["kp"].get<double>(), r.losses[0].keypoints);
}

// --init: a run started from a trained KPN's file starts at that network's loss, far below
// a fresh one's; --init with --init-backbone, or a file that is no KPN, is refused.
TEST_F(TrainKpn, InitStartsFromAnotherNetworksWeights) {
  KpnTrainOptions o = base("init_src");
  o.batch_size = 4;  // the whole set, no augmentation: every step sees the same batch
  o.augment = false;
  o.epochs_stage1 = 12;
  o.epochs_stage2 = 0;
  const KpnTrainResult src = train_kpn(o);

  o.out_dir = root_ + "/init_scratch";
  o.max_iterations = 1;
  const KpnTrainResult scratch = train_kpn(o);
  o.out_dir = root_ + "/init_from";
  o.init = src.weights_path;
  const KpnTrainResult from = train_kpn(o);
  ASSERT_EQ(scratch.losses.size(), 1u);
  ASSERT_EQ(from.losses.size(), 1u);
  EXPECT_EQ(scratch.losses[0].keypoints, src.losses[0].keypoints);  // same seed, same batch
  EXPECT_LT(from.losses[0].keypoints, 0.8 * scratch.losses[0].keypoints);

  o.init_backbone = src.weights_path;
  EXPECT_THROW(train_kpn(o), std::invalid_argument);
  o.init_backbone.clear();
  o.init = root_ + "/data/camera.json";
  try {
    train_kpn(o);
    FAIL() << "expected an error for a file that is no weights file";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("camera.json"), std::string::npos) << e.what();
  }
}

// Neighbour cells (--cell-radius): the loss falls, every cell around the object is trained,
// and the weights say the centre is decoded without the sigmoid (a paper-form run writes
// no such key, as before it existed).
TEST_F(TrainKpn, NeighbourCellsWriteTheFreeCentre) {
  KpnTrainOptions o = base("neighbours");
  o.batch_size = 4;
  o.augment = false;
  o.epochs_stage1 = 12;
  o.epochs_stage2 = 0;
  o.loss.cell_radius = 1;
  const KpnTrainResult r = train_kpn(o);
  EXPECT_LT(r.losses.back().keypoints, 0.7 * r.losses.front().keypoints);
  const nn::TensorFile f = nn::load_tensor_file(r.weights_path);
  EXPECT_EQ(f.metadata.at("centre_offset"), "linear");
  // The BOP id of each class, for inference to find an object's class (kpn_proposer.h).
  EXPECT_EQ(f.metadata.at("object_ids"), "1");
  EXPECT_EQ(KpnProposer(r.weights_path).class_of(1, -1), 0);
  // The zoom pass's share: the median box share of the training images (zoom_window.h).
  const double share = median_box_share(data::read_bop(o.dataset, o.split));
  ASSERT_GT(share, 0);
  EXPECT_NEAR(std::stod(f.metadata.at("zoom_fill")), share, 1e-3 * share);
  EXPECT_NEAR(KpnProposer(r.weights_path).trained_zoom_fill(), share, 1e-3 * share);
  // 1 instance per image, up to 9 object cells on each of the grids 2, 4 and 8.
  EXPECT_GT(r.losses.back().responsible, 4 * 3);
  EXPECT_EQ(KpnTrainOptions{}.loss.cell_radius, 1);  // the trainer's default
  KpnTrainOptions paper = base("paper_cells");
  paper.loss.cell_radius = 0;
  paper.epochs_stage1 = 1;
  paper.epochs_stage2 = 0;
  const nn::TensorFile pf = nn::load_tensor_file(train_kpn(paper).weights_path);
  EXPECT_EQ(pf.metadata.count("centre_offset"), 0u);
  // Augmented with zoom views (the default): the zoom pass's share is their range's middle.
  ASSERT_GT(paper.zoom_views, 0);
  EXPECT_NEAR(std::stod(pf.metadata.at("zoom_fill")),
              0.5 * (paper.zoom_fill_min + paper.zoom_fill_max), 1e-4);
}

// A run interrupted after 5 steps and resumed from its last checkpoint produces the same
// losses, bit for bit, as a run that was never interrupted.
// Two replicas (pipeline/replicas.h) train as one network stepping the same micro-batches
// one after another: the same losses at every step (the layers on one thread in both runs).
TEST_F(TrainKpn, ReplicasTrainAsMicroBatchesDo) {
  const int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  KpnTrainOptions a = base("replicas2");
  a.replicas = 2;  // batch 2: one image per replica
  KpnTrainOptions b = base("micro1");
  b.replicas = 1;
  b.micro_batch = 1;
  const KpnTrainResult ra = train_kpn(a), rb = train_kpn(b);
  omp_set_num_threads(threads);
  ASSERT_EQ(ra.losses.size(), 8u);
  ASSERT_EQ(rb.losses.size(), 8u);
  for (size_t i = 0; i < 8; ++i) {
    EXPECT_EQ(ra.losses[i].total, rb.losses[i].total) << "step " << i + 1;
    EXPECT_EQ(ra.losses[i].keypoints, rb.losses[i].keypoints) << "step " << i + 1;
  }
  KpnTrainOptions odd = base("odd");
  odd.batch_size = 3;
  odd.replicas = 2;
  try {
    train_kpn(odd);
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("does not divide into 2 replicas"), std::string::npos)
        << e.what();
  }
}

TEST_F(TrainKpn, ResumeIsExact) {
  const KpnTrainResult full = train_kpn(base("full"));
  ASSERT_EQ(full.losses.size(), 8u);  // 4 epochs x 2 batches

  KpnTrainOptions o = base("resumed");
  o.max_iterations = 5;  // "killed" after step 5; last checkpoint: end of epoch 1 (step 4)
  const KpnTrainResult first = train_kpn(o);
  ASSERT_EQ(first.losses.size(), 5u);
  const nn::TensorFile ck = nn::load_tensor_file(o.out_dir + "/kpn_checkpoint.cnt");
  EXPECT_EQ(read_counters(ck, "ck", "kpn").iteration, 4);
  o.max_iterations = -1;
  o.resume = true;
  const KpnTrainResult rest = train_kpn(o);
  ASSERT_EQ(rest.losses.size(), 4u);
  for (size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(rest.losses[i].total, full.losses[4 + i].total) << "step " << 5 + i;
    EXPECT_EQ(rest.losses[i].keypoints, full.losses[4 + i].keypoints) << "step " << 5 + i;
  }
  const nn::TensorFile a = nn::load_tensor_file(full.weights_path);
  const nn::TensorFile b = nn::load_tensor_file(rest.weights_path);
  ASSERT_EQ(a.tensors.size(), b.tensors.size());
  for (size_t t = 0; t < a.tensors.size(); ++t)
    for (int64_t i = 0; i < a.tensors[t].second.numel(); ++i)
      ASSERT_EQ(a.tensors[t].second[i], b.tensors[t].second[i]) << a.tensors[t].first;
  // The log holds each iteration once, the resumed part rewritten.
  const auto log = read_log(o.out_dir + "/kpn_log.jsonl");
  ASSERT_EQ(log.size(), 8u);
  for (size_t i = 0; i < 8; ++i) EXPECT_EQ(log[i]["iteration"], static_cast<int>(i) + 1);
}

TEST_F(TrainKpn, NonFiniteLossStopsAndKeepsTheCheckpoint) {
  KpnTrainOptions o = base("nan");
  o.lr = 1e30;  // the first update overflows the output layer
  o.checkpoint_every = 1;
  try {
    train_kpn(o);
    FAIL() << "expected TrainingDiverged";
  } catch (const TrainingDiverged& e) {
    EXPECT_NE(std::string(e.what()).find("non-finite"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("kpn_checkpoint.cnt"), std::string::npos) << e.what();
  }
  // Whatever checkpoint exists is a complete, loadable file of finite numbers.
  if (fs::exists(o.out_dir + "/kpn_checkpoint.cnt")) {
    const nn::TensorFile ck = nn::load_tensor_file(o.out_dir + "/kpn_checkpoint.cnt");
    for (const auto& [name, t] : ck.tensors)
      for (int64_t i = 0; i < t.numel(); ++i) ASSERT_TRUE(std::isfinite(t[i])) << name;
  }
  EXPECT_FALSE(fs::exists(o.out_dir + "/kpn.cnt"));
}

TEST_F(TrainKpn, BadInput) {
  KpnTrainOptions o = base("bad");
  o.dataset = root_ + "/no-such-dataset";
  EXPECT_ANY_THROW(train_kpn(o));
  o = base("bad");
  o.input_size = 70;
  EXPECT_THROW(train_kpn(o), std::invalid_argument);
  o = base("bad2");
  o.resume = true;  // nothing to resume from
  EXPECT_ANY_THROW(train_kpn(o));
}

// `train-kpn --benchmark`'s bare step runs on one network or on the loop's replicas, and
// names what it cannot split.
TEST(BareKpnStep, RunsOnReplicasAndChecksItsArguments) {
  nn::models::KpnConfig cfg;
  cfg.width = 1.0 / 32;
  cfg.input_size = 64;
  for (int replicas : {1, 2}) {
    const double s = bare_kpn_step_seconds(cfg, 2, 2, replicas);
    EXPECT_GT(s, 0) << replicas;
    EXPECT_LT(s, 60) << replicas;
  }
  try {
    bare_kpn_step_seconds(cfg, 3, 2, 2);
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("a multiple of the 2 replicas"), std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace cullnet::pipeline
