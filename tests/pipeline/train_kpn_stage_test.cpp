// train-kpn keeps its schedule across a resume: the stage switch comes from the plan the
// checkpoint records (pipeline/schedule_plan.h; a time budget may have moved it), not from
// the epoch counts; and a budget fits the plan after the warm-up and records it.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "nn/io/tensor_file.h"
#include "pipeline/checkpoint.h"
#include "pipeline/train_kpn.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

std::vector<std::string> logged_stages(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::string> stages;
  std::string line;
  while (std::getline(in, line)) stages.push_back(nlohmann::json::parse(line).at("stage"));
  return stages;
}

TEST(TrainKpnStage, ResumeKeepsTheStageSwitchOfTheCheckpointsPlan) {
  const std::string root = test::scratch_dir("train_kpn_stage");
  test::make_tiny_dataset(root + "/data", {{"train", 4}}, 64, 64, 5);
  KpnTrainOptions o;
  o.dataset = root + "/data";
  o.width = 1.0 / 32;
  o.input_size = 64;
  o.batch_size = 2;  // 2 steps per epoch
  o.epochs_stage1 = 2;
  o.epochs_stage2 = 1;
  o.workers = 1;
  o.progress = false;
  o.checkpoint_every = 100;  // checkpoints at epoch ends only
  // saved_stage 1: the plan as written (stage 2 from step 4); 2: moved to step 2.
  for (const int saved_stage : {1, 2}) {
    SCOPED_TRACE(saved_stage);
    o.out_dir = root + "/stage" + std::to_string(saved_stage);
    o.resume = false;
    o.max_iterations = 3;  // last checkpoint: end of epoch 0 (step 2), in stage 1
    train_kpn(o);
    const std::string ckpt = o.out_dir + "/kpn_checkpoint.cnt";
    nn::TensorFile file = nn::load_tensor_file(ckpt);
    TrainCounters c = read_counters(file, ckpt, "kpn");
    ASSERT_EQ(c.iteration, 2);
    ASSERT_EQ(c.stage, 1);
    ASSERT_EQ(c.plan.iterations, 6);
    ASSERT_EQ(c.plan.stage2_iteration, 4);
    if (saved_stage == 2) c.plan.stage2_iteration = 2;
    write_counters(file, c);
    nn::save_tensor_file(ckpt, file);

    o.resume = true;
    o.max_iterations = -1;
    const KpnTrainResult r = train_kpn(o);
    ASSERT_TRUE(r.finished);
    // Steps 3-4 are epoch 1 (stage 1 by the schedule), 5-6 epoch 2 (stage 2).
    const std::string s = std::to_string(saved_stage);
    EXPECT_EQ(logged_stages(o.out_dir + "/kpn_log.jsonl"),
              (std::vector<std::string>{"1", "1", s, s, "2", "2"}));
    // And the loss of step 3 is that stage's: stage 1 L_pt + L_id (lambdas 1), stage 2
    // adds the confidence terms (eq. 4).
    const KpnLossTerms& t = r.losses[0];
    const double confidence = t.total - (t.keypoints + t.id);
    if (saved_stage == 1)
      EXPECT_NEAR(confidence, 0, 1e-9 * t.total);
    else
      EXPECT_GT(confidence, 1e-6);
  }
  fs::remove_all(root);
}

TEST(TrainKpnStage, ABudgetFitsThePlanAfterTheWarmupAndRecordsIt) {
  const std::string root = test::scratch_dir("train_kpn_budget");
  test::make_tiny_dataset(root + "/data", {{"train", 4}}, 64, 64, 5);
  KpnTrainOptions o;
  o.dataset = root + "/data";
  o.out_dir = root + "/run";
  o.width = 1.0 / 32;
  o.input_size = 64;
  o.batch_size = 1;  // 4 steps per epoch, 80 in all: more than the 60-step warm-up
  o.epochs_stage1 = 4;
  o.epochs_stage2 = 16;
  o.lr_steps = {10, 16};
  o.workers = 1;
  o.progress = false;
  o.max_seconds = 1e6;  // everything fits: the epoch schedule is kept
  const KpnTrainResult r = train_kpn(o);
  EXPECT_TRUE(r.finished);
  EXPECT_EQ(r.iterations, 80);
  const std::string ckpt = o.out_dir + "/kpn_checkpoint.cnt";
  const TrainCounters c = read_counters(nn::load_tensor_file(ckpt), ckpt, "kpn");
  EXPECT_EQ(c.plan.iterations, 80);
  EXPECT_EQ(c.plan.stage2_iteration, 16);
  EXPECT_EQ(c.plan.lr_steps, (std::vector<int64_t>{40, 64}));
  EXPECT_FALSE(c.plan.scaled);
  // The log says when the plan was fixed (after step 60) and what it is.
  std::ifstream in(o.out_dir + "/kpn_log.jsonl");
  std::string line, plan;
  int64_t at = -1;
  double lr_last = 0;
  while (std::getline(in, line)) {
    const auto j = nlohmann::json::parse(line);
    if (j.contains("plan")) plan = j.at("plan"), at = j.at("iteration");
    if (j.contains("lr")) lr_last = j.at("lr");
  }
  EXPECT_EQ(at, 60);
  EXPECT_NE(plan.find("the epoch schedule fits: 80 iterations"), std::string::npos) << plan;
  EXPECT_NEAR(lr_last, o.lr * 0.01, 1e-12);  // both lr steps were applied
  fs::remove_all(root);
}

}  // namespace
}  // namespace cullnet::pipeline
