// Two objects through the whole pipeline, briefly (as ShortPipeline for one): a rendered
// two-object set with occlusion and empty images, one KPN for both, one CullNet per
// object, the per-object evaluation with detection, and infer over both objects.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "data/bop.h"
#include "data/synth.h"
#include "nn/io/tensor_file.h"
#include "pipeline/bop_csv.h"
#include "pipeline/evaluate.h"
#include "pipeline/infer.h"
#include "pipeline/train_cull.h"
#include "pipeline/train_kpn.h"
#include "render/primitives.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

TEST(MultiObjectPipeline, TwoObjectsTrainEvaluateAndInfer) {
  const std::string root = test::scratch_dir("multi_pipeline");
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
  data::synthesize({{&box, 1, false}, {&ball, 5, false}}, root + "/data", so);

  KpnTrainOptions ko;
  ko.dataset = root + "/data";
  ko.out_dir = root + "/kpn";
  ko.width = 1.0 / 32, ko.input_size = 64, ko.batch_size = 2;
  ko.epochs_stage1 = 1, ko.epochs_stage2 = 1;
  ko.workers = 1, ko.progress = false;
  const KpnTrainResult kr = train_kpn(ko);
  EXPECT_EQ(kr.classes, 2);
  EXPECT_EQ(nn::load_tensor_file(kr.weights_path).metadata.at("object_ids"), "1,5");

  std::vector<std::string> culls;
  for (int id : {1, 5}) {
    CullTrainOptions co;
    co.dataset = root + "/data";
    co.kpn_weights = kr.weights_path;
    co.object_id = id;
    co.out_dir = root + "/cull_" + std::to_string(id);
    co.width = 1.0 / 32, co.patch_size = 32, co.k = 2, co.truth_perturbations = 2;
    co.batch_size = 4, co.epochs = 1, co.progress = false;
    culls.push_back(train_cull(co).weights_path);
  }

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
  EvalOptions eo;
  eo.dataset = root + "/data";
  eo.kpn = kr.weights_path;
  eo.ks = {1, 2};
  eo.out_dir = root + "/report";
  eo.ransac.iterations = 10;
  eo.overlays = 0;
  eo.progress = false;
  eo.min_confidence = 0.2;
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
  fs::remove_all(root);
}

}  // namespace
}  // namespace cullnet::pipeline
