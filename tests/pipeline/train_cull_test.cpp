#include "pipeline/train_cull.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"
#include "pipeline/checkpoint.h"
#include "pipeline/train_kpn.h"
#include "pose/model_info.h"
#include "pose/rotation.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

class TrainCull : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = test::scratch_dir("train_cull");
    const test::TinyDataset d = test::make_tiny_dataset(root_ + "/data", {{"train", 4}}, 64, 64, 9);
    test::write_box_kpn(root_ + "/kpn.cnt", d);
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }
  static CullTrainOptions base(const std::string& out) {
    CullTrainOptions o;
    o.dataset = root_ + "/data";
    o.kpn_weights = root_ + "/kpn.cnt";
    o.out_dir = root_ + "/" + out;
    o.width = 1.0 / 32;
    o.patch_size = 32;
    o.k = 3;
    o.batch_size = 4;
    o.epochs = 2;
    o.lr_step = 1;
    o.checkpoint_every = 5;
    o.progress = false;
    return o;
  }
  static std::string root_;
};
std::string TrainCull::root_;

TEST_F(TrainCull, LossFallsAndWeightsLoad) {
  CullTrainOptions o = base("falls");
  o.epochs = 3;
  o.lr = 0.05;
  const CullTrainResult r = train_cull(o);
  ASSERT_TRUE(r.finished);
  ASSERT_GE(r.losses.size(), 6u);
  const size_t n = r.losses.size();
  const double first = (r.losses[0] + r.losses[1]) / 2,
               last = (r.losses[n - 1] + r.losses[n - 2]) / 2;
  EXPECT_LT(last, first);
  const auto net = nn::models::load_network(r.weights_path);
  EXPECT_TRUE(net.cullnet != nullptr);
  EXPECT_TRUE(fs::exists(o.out_dir + "/cullnet_log.jsonl"));
}

TEST_F(TrainCull, ResumeIsExact) {
  const CullTrainResult full = train_cull(base("full"));
  ASSERT_TRUE(full.finished);
  const size_t per_epoch = full.losses.size() / 2;
  CullTrainOptions o = base("resumed");
  o.max_iterations = static_cast<int64_t>(per_epoch) + 1;  // "killed" one step into epoch 1
  train_cull(o);
  EXPECT_EQ(
      read_counters(nn::load_tensor_file(o.out_dir + "/cullnet_checkpoint.cnt"), "ck", "cullnet")
          .iteration,
      static_cast<int64_t>(per_epoch));
  o.max_iterations = -1;
  o.resume = true;
  const CullTrainResult rest = train_cull(o);
  ASSERT_EQ(rest.losses.size(), full.losses.size() - per_epoch);
  for (size_t i = 0; i < rest.losses.size(); ++i)
    EXPECT_EQ(rest.losses[i], full.losses[per_epoch + i]) << "step " << per_epoch + i + 1;
}

// A random KPN proposes degenerate keypoints that EPnP rejects: training then falls back
// to poses around the ground truth, or refuses with a clear message when told not to.
TEST_F(TrainCull, FallsBackToPosesAroundTheTruth) {
  nn::models::KpnConfig kc;
  kc.input_size = 64, kc.width = 1.0 / 32, kc.classes = 1;
  nn::models::KeypointProposalNet kpn(kc);
  kpn.init(11);
  nn::models::save_network(root_ + "/random_kpn.cnt", kpn);
  CullTrainOptions o = base("fallback");
  o.kpn_weights = root_ + "/random_kpn.cnt";
  o.epochs = 1;
  const CullTrainResult r = train_cull(o);
  EXPECT_TRUE(r.finished);
  EXPECT_EQ(r.images, 4);
  EXPECT_GT(r.truth_fallback_images, 0);
  o.truth_fallback = false;
  if (r.truth_fallback_images == 4) {
    EXPECT_THROW(train_cull(o), std::runtime_error);
  }
}

TEST_F(TrainCull, BadInput) {
  CullTrainOptions o = base("bad");
  o.kpn_weights = root_ + "/missing.cnt";
  EXPECT_ANY_THROW(train_cull(o));
  o = base("bad");
  o.object_id = 7;
  EXPECT_THROW(train_cull(o), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pipeline
