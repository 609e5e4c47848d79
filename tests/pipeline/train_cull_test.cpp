#include "pipeline/train_cull.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cull_resume_check.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"
#include "pipeline/checkpoint.h"
#include "pipeline/pose_estimator.h"
#include "pipeline/train_kpn.h"
#include "pose/model_info.h"
#include "pose/rotation.h"
#include "render/patch.h"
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
    o.truth_perturbations = 5;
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

// --init: at lr 1e-30 no weight moves by a rounding step, so the weights written are the
// init file's (a fresh start's differ by far more); a KPN file is refused by name.
TEST_F(TrainCull, InitStartsFromAnotherCullNetsWeights) {
  const CullTrainResult src = train_cull(base("init_src"));
  CullTrainOptions o = base("init_from");
  o.init = src.weights_path;
  o.lr = 1e-30;
  o.epochs = 1;
  const CullTrainResult from = train_cull(o);
  const nn::TensorFile a = nn::load_tensor_file(src.weights_path);
  const nn::TensorFile b = nn::load_tensor_file(from.weights_path);
  ASSERT_EQ(a.tensors.size(), b.tensors.size());
  for (size_t t = 0; t < a.tensors.size(); ++t)
    for (int64_t i = 0; i < a.tensors[t].second.numel(); ++i)
      ASSERT_NEAR(a.tensors[t].second[i], b.tensors[t].second[i],
                  1e-20 + 1e-6 * std::abs(a.tensors[t].second[i]))
          << a.tensors[t].first;

  o.out_dir = root_ + "/init_bad";
  o.init = o.kpn_weights;
  try {
    train_cull(o);
    FAIL() << "expected an error for a KPN file";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("kpn.cnt: arch 'kpn-darknet53'"), std::string::npos)
        << e.what();
  }
}

TEST_F(TrainCull, ResumeIsExact) {
  test::expect_cull_resume_is_exact(train_cull(base("full")), base("full"),
                                    base("resumed").out_dir);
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

// The authors' training poses (top-k, the truth, perturbed truths): the targets of eq. 2-3
// cover [0, 1], not only the low end that a weak KPN's proposals reach.
TEST_F(TrainCull, TargetsSpanZeroToOne) {
  CullTrainOptions o = base("targets");
  o.max_iterations = 0;  // the histogram is made before the first step
  const CullTrainResult r = train_cull(o);
  ASSERT_EQ(r.target_histogram.size(), 10u);
  int64_t total = 0, middle = 0;
  for (size_t b = 0; b < 10; ++b) {
    total += r.target_histogram[b];
    if (b >= 1 && b <= 8) middle += r.target_histogram[b];
  }
  EXPECT_GE(total, 4 * (1 + o.truth_perturbations));
  EXPECT_LT(r.target_min, 0.1);
  EXPECT_GT(r.target_max, 0.9);
  EXPECT_GT(middle, 0);
  // The paper's scheme on the same KPN (the proposals and copies of them) stays far from 1.
  o.perturb_proposals = true;
  o.out_dir += "_proposals";
  const CullTrainResult p = train_cull(o);
  EXPECT_LT(p.target_max, 0.9);
}

// The KPN pass runs one image per thread: any thread count gives the same proposals, so
// the same targets, to the last bit.
TEST_F(TrainCull, KpnPassIsTheSameWithAnyThreadCount) {
  CullTrainOptions o = base("threads1");
  o.max_iterations = 0;
  const int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  const CullTrainResult one = train_cull(o);
  omp_set_num_threads(std::max(2, threads));
  o.out_dir = root_ + "/threads2";
  const CullTrainResult two = train_cull(o);
  omp_set_num_threads(threads);
  EXPECT_EQ(one.images, two.images);
  EXPECT_EQ(one.truth_fallback_images, two.truth_fallback_images);
  EXPECT_EQ(one.target_histogram, two.target_histogram);
  EXPECT_EQ(one.target_min, two.target_min);
  EXPECT_EQ(one.target_max, two.target_max);
  EXPECT_EQ(one.images, 4);
}

// Colour jitter and crop jitter change the patches, the same way for the same seed.
TEST_F(TrainCull, AugmentationIsSeededAndChangesTheLoss) {
  auto first_losses = [&](bool augment, const std::string& out) {
    CullTrainOptions o = base(out);
    o.augment = augment;
    o.max_iterations = 2;
    return train_cull(o).losses;
  };
  const std::vector<double> a = first_losses(true, "aug_a"), b = first_losses(true, "aug_b"),
                            none = first_losses(false, "aug_none");
  ASSERT_EQ(a.size(), 2u);
  EXPECT_EQ(a, b);
  EXPECT_NE(a[0], none[0]);
}

TEST_F(TrainCull, CropJitterMovesTheWindow) {
  const test::TinyDataset d = test::make_tiny_dataset(root_ + "/jitter", {{"train", 1}}, 64, 64, 9);
  const data::Dataset ds = data::read_bop(d.root, "train");
  PoseEstimatorOptions eo;
  eo.use_cullnet = false;
  eo.mesh_scale = ds.objects.begin()->second.model_scale;
  eo.patch_size = 32;
  PoseEstimator est(root_ + "/kpn.cnt", "", ds.objects.begin()->second.model_path, eo);
  const render::Image img = render::load_image(ds.samples[0].image_path);
  std::vector<PoseHypothesis> hyps(3);
  for (auto& h : hyps) h.valid = true, h.pose = ds.samples[0].instances[0].pose;
  const nn::Tensor plain = est.make_patches(img, d.K, hyps);
  std::vector<render::CropJitter> crops(3);
  crops[1].scale = 1.2;
  crops[2].shift_x = 0.2;
  const nn::Tensor jittered = est.make_patches(img, d.K, hyps, nullptr, &crops);
  const int64_t n = plain.numel() / 3;
  auto same = [&](int64_t i) {
    return std::equal(plain.data() + i * n, plain.data() + (i + 1) * n, jittered.data() + i * n);
  };
  EXPECT_TRUE(same(0));  // the identity jitter
  EXPECT_FALSE(same(1));
  EXPECT_FALSE(same(2));
  crops.resize(2);
  EXPECT_THROW(est.make_patches(img, d.K, hyps, nullptr, &crops), std::invalid_argument);
}

// --patch-padding: the weights file records it, a PoseEstimator on that file crops with it
// (the patch differs from the tight crop's and equals the padded one train-cull's own
// estimator makes), a checkpoint of another padding is not resumed, and a file without
// the key is the tight crop.
TEST_F(TrainCull, PatchPaddingTravelsWithTheWeights) {
  CullTrainOptions o = base("padding");
  o.epochs = 1;
  o.patch_padding = 0.25;
  const CullTrainResult r = train_cull(o);
  ASSERT_TRUE(r.finished);
  const auto net = nn::models::load_network(r.weights_path);
  EXPECT_DOUBLE_EQ(nn::models::patch_padding_from_metadata(net.metadata, r.weights_path), 0.25);

  const data::Dataset ds = data::read_bop(root_ + "/data", "train");
  const auto& obj = ds.objects.begin()->second;
  PoseEstimatorOptions eo;
  eo.mesh_scale = obj.model_scale;
  PoseEstimator padded(root_ + "/kpn.cnt", r.weights_path, obj.model_path, eo);
  EXPECT_DOUBLE_EQ(padded.options().patch_padding, 0.25);
  eo.use_cullnet = false;
  eo.patch_size = 32;
  PoseEstimator tight(root_ + "/kpn.cnt", "", obj.model_path, eo);
  eo.patch_padding = 0.25;
  PoseEstimator trainer_like(root_ + "/kpn.cnt", "", obj.model_path, eo);

  const render::Image img = render::load_image(ds.samples[0].image_path);
  std::vector<PoseHypothesis> hyps(1);
  hyps[0].valid = true;
  hyps[0].pose = ds.samples[0].instances[0].pose;
  const nn::Tensor a = padded.make_patches(img, ds.samples[0].K, hyps);
  const nn::Tensor b = trainer_like.make_patches(img, ds.samples[0].K, hyps);
  const nn::Tensor c = tight.make_patches(img, ds.samples[0].K, hyps);
  ASSERT_EQ(a.numel(), c.numel());
  EXPECT_TRUE(std::equal(a.data(), a.data() + a.numel(), b.data()));
  EXPECT_FALSE(std::equal(a.data(), a.data() + a.numel(), c.data()));

  CullTrainOptions other = o;
  other.patch_padding = 0.1;
  other.epochs = 2;
  other.resume = true;
  try {
    train_cull(other);
    ADD_FAILURE() << "a checkpoint of padding 0.25 was resumed with 0.1";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("patch_padding"), std::string::npos) << e.what();
  }
  other.patch_padding = 1.5;
  other.resume = false;
  EXPECT_THROW(train_cull(other), std::invalid_argument);

  nn::models::Metadata m;
  EXPECT_EQ(nn::models::patch_padding_from_metadata(m, "f.cnt"), 0.0);
  m[nn::models::kPatchPaddingKey] = "-0.1";
  EXPECT_THROW(nn::models::patch_padding_from_metadata(m, "f.cnt"), nn::FormatError);
  m[nn::models::kPatchPaddingKey] = "wide";
  EXPECT_THROW(nn::models::patch_padding_from_metadata(m, "f.cnt"), nn::FormatError);
}

// lr of each logged iteration.
std::vector<double> logged_lr(const std::string& path) {
  std::vector<double> lr;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) {
      const nlohmann::json j = nlohmann::json::parse(line);
      if (j.contains("lr")) lr.push_back(j.at("lr").get<double>());  // (not the plan's lines)
    }
  return lr;
}

// A budget of 0 s leaves nothing after the warm-up, whatever the rate: the plan is then
// the warm-up's 3 steps and one step at lr / 10 (fit_plan keeps the last lr phase), so
// the run is deterministic. The spent budget stops it at step 3 with its weights and the
// plan in the checkpoint (schedule not finished); a resume without a budget finishes
// that plan: one step, at lr / 10.
TEST_F(TrainCull, BudgetPlanStopsWhenSpentAndResumesThePlan) {
  CullTrainOptions o = base("budget");
  o.max_seconds = 0;
  o.budget_warmup = {0, 3};
  const CullTrainResult cut = train_cull(o);
  EXPECT_FALSE(cut.finished);
  EXPECT_EQ(cut.iterations, 3);
  EXPECT_EQ(cut.plan.iterations, 4);
  EXPECT_EQ(cut.plan.lr_steps, std::vector<int64_t>{3});
  EXPECT_TRUE(cut.plan.scaled);
  EXPECT_TRUE(fs::exists(cut.weights_path));

  CullTrainOptions k = o;
  k.max_seconds = -1;  // the plan comes from the checkpoint
  k.resume = true;
  const CullTrainResult rest = train_cull(k);
  EXPECT_TRUE(rest.finished);
  EXPECT_EQ(rest.iterations, 4);
  ASSERT_EQ(rest.losses.size(), 1u);
  const std::vector<double> lr = logged_lr(o.out_dir + "/cullnet_log.jsonl");
  ASSERT_GE(lr.size(), 4u);
  EXPECT_DOUBLE_EQ(lr[2], o.lr);
  EXPECT_DOUBLE_EQ(lr.back(), o.lr * 0.1);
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
