// train-kpn keeps the loss stage across a resume: a checkpoint that records stage 2 (as
// one written after --max-seconds switched it early) resumes in stage 2 even within the
// stage-1 epochs; one that records stage 1 resumes in stage 1.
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

TEST(TrainKpnStage, ResumeKeepsTheStageOfTheCheckpoint) {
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
    c.stage = saved_stage;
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

}  // namespace
}  // namespace cullnet::pipeline
