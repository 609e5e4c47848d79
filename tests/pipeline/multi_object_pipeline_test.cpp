// Two objects through the whole pipeline, briefly (as ShortPipeline for one): a rendered
// two-object set with occlusion and empty images, one KPN for both, one CullNet per
// object or one shared by both (train-cull --all-objects), the per-object evaluation with
// detection, and infer over both objects.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "cull_resume_check.h"
#include "data/bop.h"
#include "data/synth.h"
#include "nn/io/tensor_file.h"
#include "pipeline/bop_csv.h"
#include "pipeline/checkpoint.h"
#include "pipeline/evaluate.h"
#include "pipeline/infer.h"
#include "pipeline/multi_object_estimator.h"
#include "pipeline/train_cull.h"
#include "pipeline/train_kpn.h"
#include "render/primitives.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

// A rendered two-object set (objects 1 and 5) and one KPN for both, shared by the tests.
class MultiObjectPipeline : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = test::scratch_dir("multi_pipeline");
    const pose::Mesh box = render::make_box({-0.04, -0.03, -0.02}, {0.05, 0.03, 0.04});
    const pose::Mesh ball = render::make_icosphere(0.04, 1);
    data::SynthOptions so;
    so.count = 12;
    so.seed = 3;
    so.width = so.height = 64;
    so.K = {60, 60, 31.5, 31.5};
    so.test_fraction = 0.5;
    so.objects_min = 1, so.objects_max = 2;
    so.empty_share = 0.2;
    so.effects = false;
    data::synthesize({{&box, 1, false}, {&ball, 5, false}}, root_ + "/data", so);

    KpnTrainOptions ko;
    ko.dataset = root_ + "/data";
    ko.out_dir = root_ + "/kpn";
    ko.width = 1.0 / 32, ko.input_size = 64, ko.batch_size = 2;
    ko.epochs_stage1 = 1, ko.epochs_stage2 = 1;
    ko.workers = 1, ko.progress = false;
    // These tests are about several objects, not the zoom pass (zoom_window_test.cpp): the
    // 2-epoch KPN's proposals stay those of the whole image, so CullNet's targets and the
    // loss-falls checks are the same in every build (its zoomed windows are anywhere).
    ko.zoom_views = 0;
    kpn_ = train_kpn(ko);
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }
  // The CullNet options of these tests, for object `id` (0 with all_objects).
  static CullTrainOptions cull_options(int id, const std::string& out) {
    CullTrainOptions co;
    co.dataset = root_ + "/data";
    co.kpn_weights = kpn_.weights_path;
    co.object_id = id;
    co.out_dir = root_ + "/" + out;
    co.width = 1.0 / 32, co.patch_size = 32, co.k = 2, co.truth_perturbations = 2;
    co.batch_size = 4, co.epochs = 1, co.progress = false;
    // The untrained KPN's first-pass proposals, as they are: these tests check training on
    // every object, and the zoom pass and shift views have tests of their own.
    co.zoom.fill = 0;
    co.zoom.shift_views = 1;
    return co;
  }
  static EvalOptions eval_options(const std::string& out) {
    EvalOptions eo;
    eo.dataset = root_ + "/data";
    eo.kpn = kpn_.weights_path;
    eo.ks = {1, 2};
    eo.out_dir = root_ + "/" + out;
    eo.ransac.iterations = 10;
    eo.overlays = 0;
    eo.progress = false;
    eo.min_confidence = 0.2;
    return eo;
  }
  static std::string root_;
  static KpnTrainResult kpn_;
};
std::string MultiObjectPipeline::root_;
KpnTrainResult MultiObjectPipeline::kpn_;

TEST_F(MultiObjectPipeline, TwoObjectsTrainEvaluateAndInfer) {
  const std::string& root = root_;
  const KpnTrainResult& kr = kpn_;
  EXPECT_EQ(kr.classes, 2);
  EXPECT_EQ(nn::load_tensor_file(kr.weights_path).metadata.at("object_ids"), "1,5");

  std::vector<std::string> culls;
  for (int id : {1, 5})
    culls.push_back(train_cull(cull_options(id, "cull_" + std::to_string(id))).weights_path);

  // Images of the test split with and without each object.
  const data::Dataset test = data::read_bop(root + "/data", "test");
  std::map<int, int> with;
  for (const auto& s : test.samples)
    for (int id : {1, 5})
      for (const auto& inst : s.instances)
        if (inst.obj_id == id) {
          ++with[id];
          break;
        }
  const EvalOptions eo = eval_options("report");
  const auto m = evaluate_objects(eo, {}, culls);
  ASSERT_EQ(m["objects"].size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    const int id = i == 0 ? 1 : 5;
    const auto& row = m["objects"][i];
    EXPECT_EQ(row["object"], id);
    EXPECT_EQ(row["images"], with[id]);
    const fs::path report = fs::path(eo.out_dir) / ("obj_" + std::to_string(id));
    std::ifstream in(report / "metrics.json");
    const auto one = nlohmann::json::parse(in);
    // Detection counts every test image: with the object or without it.
    EXPECT_EQ(one["detection"]["images_with_object"], with[id]);
    EXPECT_EQ(one["detection"]["images_without_object"],
              static_cast<int>(test.samples.size()) - with[id]);
    EXPECT_DOUBLE_EQ(one["detection"]["threshold"].get<double>(), 0.2);
    // Each object's results.csv names that object only.
    for (const auto& b : read_bop_csv((report / "results.csv").string())) EXPECT_EQ(b.obj_id, id);
  }
  EXPECT_TRUE(m["mean"].contains("argmax_acc_2d_5px"));
  EXPECT_TRUE(fs::exists(eo.out_dir + "/metrics.md"));
  EXPECT_THROW(evaluate_objects(eo, {1, 5}, {culls[0], culls[1], culls[0]}), std::invalid_argument);

  InferOptions io;
  io.kpn = kr.weights_path;
  for (size_t i = 0; i < 2; ++i) {
    ObjectModel obj;
    obj.mesh_path = data::bop_model_path(root + "/data", i == 0 ? 1 : 5);
    obj.mesh_scale = 0.001;
    obj.cullnet_weights = culls[i];
    io.objects.push_back(obj);  // ids from the KPN file: 1 and 5
  }
  io.camera = "60,60,31.5,31.5";
  for (const auto& s : test.samples) io.images.push_back(s.image_path);
  io.csv = root + "/infer.csv";
  const auto all = run_infer(io);
  ASSERT_EQ(all.size(), test.samples.size());
  for (const auto& j : all) {
    ASSERT_EQ(j["objects"].size(), 2u);
    EXPECT_EQ(j["objects"][0]["obj_id"], 1);
    EXPECT_EQ(j["objects"][1]["obj_id"], 5);
  }
  for (const auto& b : read_bop_csv(io.csv)) EXPECT_TRUE(b.obj_id == 1 || b.obj_id == 5);
}

// train-cull --all-objects: one CullNet on the patches of both objects, exactly the union
// of what the two per-object runs train on (each image counts once per object it shows,
// so a run that dropped one object's patches fails the counts). Its loss falls, and its
// one file serves both objects in eval and in MultiObjectEstimator, where each object's
// patch carries the mask of its own mesh: the same pose scores differently for each.
TEST_F(MultiObjectPipeline, SharedCullNetTrainsOnEveryObjectAndServesBoth) {
  const data::Dataset train = data::read_bop(root_ + "/data", "train");
  std::map<int, int> with;  // training images showing each object
  int both = 0;
  for (const auto& s : train.samples) {
    std::set<int> ids;
    for (const auto& inst : s.instances) ids.insert(inst.obj_id);
    for (int id : ids) ++with[id];
    both += ids.size() == 2 ? 1 : 0;
  }
  ASSERT_EQ(with.size(), 2u);
  EXPECT_GT(both, 0);            // some image shows both objects
  std::map<int, int64_t> alone;  // patches per epoch of each per-object run
  for (int id : {1, 5}) {
    CullTrainOptions co = cull_options(id, "count_" + std::to_string(id));
    co.max_iterations = 0;  // the KPN pass and the counts only
    const CullTrainResult r = train_cull(co);
    EXPECT_EQ(r.images, with[id]);
    EXPECT_EQ(r.object_images, (std::map<int, int>{{id, with[id]}}));
    alone[id] = r.object_patches.at(id);
    EXPECT_EQ(r.patches, alone[id]);
  }

  CullTrainOptions co = cull_options(0, "shared");
  co.all_objects = true;
  co.epochs = 4, co.lr = 0.05;
  const CullTrainResult r = train_cull(co);
  ASSERT_TRUE(r.finished);
  EXPECT_EQ(r.images, with[1] + with[5]);
  EXPECT_EQ(r.object_images, with);
  EXPECT_EQ(r.object_patches, alone);
  EXPECT_EQ(r.patches, alone[1] + alone[5]);
  const int64_t per_epoch = (r.patches + co.batch_size - 1) / co.batch_size;
  ASSERT_EQ(static_cast<int64_t>(r.losses.size()), co.epochs * per_epoch);
  auto epoch_mean = [&](int64_t e) {
    double sum = 0;
    for (int64_t i = e * per_epoch; i < (e + 1) * per_epoch; ++i)
      sum += r.losses[static_cast<size_t>(i)];
    return sum / static_cast<double>(per_epoch);
  };
  EXPECT_LT(epoch_mean(co.epochs - 1), epoch_mean(0));

  // One --cull for both objects in eval --all-objects.
  const auto m = evaluate_objects(eval_options("shared_report"), {}, {r.weights_path});
  ASSERT_EQ(m["objects"].size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(m["objects"][i]["object"], i == 0 ? 1 : 5);
    EXPECT_TRUE(m["objects"][i]["cullnet_acc_2d_5px"].is_number());
  }

  // One file for both objects of a MultiObjectEstimator.
  std::vector<ObjectModel> models(2);
  for (size_t i = 0; i < 2; ++i) {
    models[i].obj_id = i == 0 ? 1 : 5;
    models[i].mesh_path = data::bop_model_path(root_ + "/data", models[i].obj_id);
    models[i].mesh_scale = 0.001;
    models[i].cullnet_weights = r.weights_path;
  }
  MultiObjectOptions mo;
  mo.k = 2;
  MultiObjectEstimator est(kpn_.weights_path, models, mo);
  const data::Sample* shown = nullptr;  // a training image with an object
  for (const auto& s : train.samples)
    if (!s.instances.empty()) shown = &s;
  ASSERT_NE(shown, nullptr);
  const render::Image img = render::load_image(shown->image_path);
  const std::vector<ObjectEstimate> all = est.estimate(img, shown->K);
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].obj_id, 1);
  EXPECT_EQ(all[1].obj_id, 5);
  for (const auto& e : all)
    for (const auto& h : e.estimate.hypotheses) {
      EXPECT_GE(h.cullnet_confidence, 0.0);
      EXPECT_LE(h.cullnet_confidence, 1.0);
    }
  std::vector<PoseHypothesis> as_1(1), as_5;
  as_1[0].valid = true;
  as_1[0].pose = shown->instances[0].pose;
  as_5 = as_1;
  est.object(0).score(img, shown->K, as_1);
  est.object(1).score(img, shown->K, as_5);
  ASSERT_FALSE(as_1[0].mask_empty);
  ASSERT_FALSE(as_5[0].mask_empty);
  EXPECT_NE(as_1[0].cullnet_confidence, as_5[0].cullnet_confidence);
}

// --all-objects keeps train-cull's exact resume and its budget plan; it is refused with
// --object, and neither mode resumes the other's checkpoint.
TEST_F(MultiObjectPipeline, SharedCullNetResumesAndKeepsTheModesApart) {
  CullTrainOptions o = cull_options(0, "shared_full");
  o.all_objects = true;
  o.epochs = 2, o.lr_step = 1, o.checkpoint_every = 3;
  test::expect_cull_resume_is_exact(train_cull(o), o, root_ + "/shared_resumed");

  auto refused = [](const CullTrainOptions& bad, const std::string& says) {
    try {
      train_cull(bad);
      ADD_FAILURE() << "not refused: " << says;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(says), std::string::npos) << e.what();
    }
  };
  CullTrainOptions with_object = o;
  with_object.out_dir = root_ + "/shared_and_one";
  with_object.object_id = 5;
  refused(with_object, "--all-objects");
  EXPECT_FALSE(fs::exists(with_object.out_dir));
  CullTrainOptions one = o;  // a one-object run on the shared checkpoint
  one.out_dir = root_ + "/shared_resumed";
  one.all_objects = false, one.resume = true;
  refused(one, "--all-objects run (objects 1,5)");
  CullTrainOptions single = cull_options(1, "single_then_shared");
  ASSERT_TRUE(train_cull(single).finished);
  single.all_objects = true, single.object_id = 0, single.resume = true, single.epochs = 2;
  refused(single, "'train/objects' is missing from the checkpoint");

  // A budget of 0 s: the warm-up's 3 steps, then the plan's last step after a resume.
  CullTrainOptions b = o;
  b.out_dir = root_ + "/shared_budget";
  b.max_seconds = 0;
  b.budget_warmup = {0, 3};
  const CullTrainResult cut = train_cull(b);
  EXPECT_FALSE(cut.finished);
  EXPECT_EQ(cut.iterations, 3);
  EXPECT_EQ(cut.plan.iterations, 4);
  EXPECT_TRUE(fs::exists(cut.weights_path));
  b.max_seconds = -1;
  b.resume = true;
  const CullTrainResult done = train_cull(b);
  EXPECT_TRUE(done.finished);
  EXPECT_EQ(done.iterations, 4);
}

}  // namespace
}  // namespace cullnet::pipeline
