#include "pipeline/multi_object_estimator.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "data/bop.h"
#include "nn/models/network_file.h"
#include "pipeline/bop_csv.h"
#include "pipeline/infer.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

// A two-class KPN that records its objects' ids (3 and 8, as train-kpn writes them), one
// without ids, and a CullNet, all random: the tests check the plumbing, not accuracy.
class MultiObject : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = test::scratch_dir("multi_object");
    ds_ = test::make_tiny_dataset(root_ + "/data", {{"test", 2}}, 80, 64, 5);
    nn::models::KpnConfig kc;
    kc.input_size = 64, kc.width = 1.0 / 32, kc.classes = 2;
    nn::models::KeypointProposalNet kpn(kc);
    kpn.init(1);
    nn::models::save_network(root_ + "/kpn.cnt", kpn, {{"object_ids", "3,8"}});
    nn::models::save_network(root_ + "/kpn_no_ids.cnt", kpn);
    nn::models::save_network(root_ + "/kpn_bad_ids.cnt", kpn, {{"object_ids", "3,3"}});
    nn::models::save_network(root_ + "/kpn_short_ids.cnt", kpn, {{"object_ids", "3"}});
    kc.classes = 1;
    nn::models::KeypointProposalNet one(kc);
    one.init(4);
    nn::models::save_network(root_ + "/kpn_one.cnt", one, {{"object_ids", "1"}});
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
  static ObjectModel model(int obj_id) {
    ObjectModel m;
    m.obj_id = obj_id;
    m.mesh_path = mesh();
    m.mesh_scale = 0.001;
    m.cullnet_weights = root_ + "/cull.cnt";
    return m;
  }
  static std::string root_;
  static test::TinyDataset ds_;
};
std::string MultiObject::root_;
test::TinyDataset MultiObject::ds_;

// One KPN forward serves both objects, and each object gets what a PoseEstimator of its
// class alone would give.
TEST_F(MultiObject, EachObjectMatchesItsOwnEstimator) {
  MultiObjectEstimator multi(root_ + "/kpn.cnt", {model(8), model(3)});
  const render::Image img = render::load_image(image(0));
  const std::vector<ObjectEstimate> got = multi.estimate(img, ds_.K);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].obj_id, 8);
  EXPECT_EQ(got[1].obj_id, 3);
  EXPECT_GT(got[0].estimate.timings.kpn, 0);
  // The image's forward is shared: without shift views (whose forwards each object runs on
  // its own last window, pipeline/shift_views.h) the second object runs none.
  MultiObjectOptions one_view;
  one_view.zoom.shift_views = 1;
  MultiObjectEstimator single(root_ + "/kpn.cnt", {model(8), model(3)}, one_view);
  const std::vector<ObjectEstimate> plain = single.estimate(img, ds_.K);
  ASSERT_EQ(plain.size(), 2u);
  EXPECT_GT(plain[0].estimate.timings.kpn, 0);
  EXPECT_EQ(plain[1].estimate.timings.kpn, 0);  // no second forward
  for (size_t i = 0; i < 2; ++i) {
    PoseEstimatorOptions eo;
    eo.mesh_scale = 0.001;
    eo.class_id = i == 0 ? 1 : 0;  // object 8 is class 1 in the file's "3,8"
    PoseEstimator alone(root_ + "/kpn.cnt", root_ + "/cull.cnt", mesh(), eo);
    const PoseEstimate ref = alone.estimate(img, ds_.K);
    const PoseEstimate& e = got[i].estimate;
    ASSERT_EQ(e.hypotheses.size(), ref.hypotheses.size()) << "object " << got[i].obj_id;
    for (size_t h = 0; h < e.hypotheses.size(); ++h) {
      EXPECT_EQ(e.hypotheses[h].kpn_confidence, ref.hypotheses[h].kpn_confidence);
      EXPECT_EQ(e.hypotheses[h].valid, ref.hypotheses[h].valid);
      EXPECT_EQ(e.hypotheses[h].row, ref.hypotheses[h].row);
      if (e.hypotheses[h].valid) {
        EXPECT_EQ(e.hypotheses[h].pose.t, ref.hypotheses[h].pose.t);
        EXPECT_EQ(e.hypotheses[h].cullnet_confidence, ref.hypotheses[h].cullnet_confidence);
      }
    }
  }
}

TEST_F(MultiObject, ObjectIdsPickTheClassOrComeFromTheFile) {
  // Without ids the objects take the file's ids in class order.
  MultiObjectEstimator by_file(root_ + "/kpn.cnt", {model(0), model(0)});
  EXPECT_EQ(by_file.obj_id(0), 3);
  EXPECT_EQ(by_file.obj_id(1), 8);
  EXPECT_EQ(by_file.object(1).options().class_id, 1);
  // A file without ids: the position in the list is the class.
  MultiObjectEstimator by_order(root_ + "/kpn_no_ids.cnt", {model(40), model(50)});
  EXPECT_EQ(by_order.object(0).options().class_id, 0);
  EXPECT_EQ(by_order.object(1).options().class_id, 1);
  try {
    MultiObjectEstimator(root_ + "/kpn.cnt", {model(5)});
    FAIL() << "object 5 is not in the KPN";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("knows objects 3, 8, not 5"), std::string::npos)
        << e.what();
  }
  EXPECT_THROW(MultiObjectEstimator(root_ + "/kpn.cnt", {model(3), model(3)}),
               std::invalid_argument);
  EXPECT_THROW(MultiObjectEstimator(root_ + "/kpn.cnt", {}), std::invalid_argument);
  EXPECT_THROW(MultiObjectEstimator(root_ + "/kpn_bad_ids.cnt", {model(3)}), std::invalid_argument);
  try {
    MultiObjectEstimator(root_ + "/kpn_short_ids.cnt", {model(3)});
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("names 1 objects for 2 classes"), std::string::npos)
        << e.what();
  }
  // Three objects for a two-class KPN without ids: the third has no class.
  EXPECT_THROW(MultiObjectEstimator(root_ + "/kpn_no_ids.cnt", {model(1), model(2), model(4)}),
               std::invalid_argument);
}

// The class of an object as the evaluation and training commands ask for it: by BOP id
// through the file's ids; a one-class KPN serves any id and any dataset class index (a
// KPN trained on a render of object 1 evaluated on a real dataset's object 5).
TEST_F(MultiObject, PoseEstimatorFindsItsClassById) {
  PoseEstimatorOptions eo;
  eo.mesh_scale = 0.001;
  eo.use_cullnet = false;
  eo.obj_id = 8;
  EXPECT_EQ(PoseEstimator(root_ + "/kpn.cnt", "", mesh(), eo).options().class_id, 1);
  eo.obj_id = 5;
  EXPECT_THROW(PoseEstimator(root_ + "/kpn.cnt", "", mesh(), eo), std::invalid_argument);
  eo.class_id = 3;  // the object's index among a real dataset's 8 objects
  const PoseEstimator one(root_ + "/kpn_one.cnt", "", mesh(), eo);
  EXPECT_EQ(one.options().class_id, 0);
  eo.obj_id = 0;
  EXPECT_EQ(PoseEstimator(root_ + "/kpn_one.cnt", "", mesh(), eo).options().class_id, 0);
  EXPECT_THROW(PoseEstimator(root_ + "/kpn_no_ids.cnt", "", mesh(), eo), std::invalid_argument);
}

// "Not found": the best score below the threshold; the hypotheses stay.
TEST_F(MultiObject, NotFoundBelowTheThreshold) {
  const render::Image img = render::load_image(image(1));
  for (bool cull : {false, true}) {
    MultiObjectOptions o;
    o.use_cullnet = cull;
    MultiObjectEstimator all(root_ + "/kpn.cnt", {model(3), model(8)}, o);
    o.min_confidence = 1.0;  // sigmoid scores never reach 1
    MultiObjectEstimator none(root_ + "/kpn.cnt", {model(3), model(8)}, o);
    const auto a = all.estimate(img, ds_.K), n = none.estimate(img, ds_.K);
    for (size_t i = 0; i < 2; ++i) {
      EXPECT_EQ(a[i].estimate.found(), a[i].estimate.has_pose());
      EXPECT_FALSE(n[i].estimate.found());
      EXPECT_EQ(n[i].estimate.has_pose(), a[i].estimate.has_pose());
      EXPECT_EQ(n[i].estimate.below_threshold, n[i].estimate.has_pose());
      ASSERT_EQ(n[i].estimate.hypotheses.size(), a[i].estimate.hypotheses.size());
    }
    // A threshold between the two objects' best scores reports one of them only.
    if (a[0].estimate.has_pose() && a[1].estimate.has_pose()) {
      auto score = [&](const PoseEstimate& e) {
        return cull ? e.best().cullnet_confidence : e.best().kpn_confidence;
      };
      const double s0 = score(a[0].estimate), s1 = score(a[1].estimate);
      if (s0 != s1) {
        o.min_confidence = (s0 + s1) / 2;
        MultiObjectEstimator half(root_ + "/kpn.cnt", {model(3), model(8)}, o);
        const auto h = half.estimate(img, ds_.K);
        EXPECT_EQ(h[0].estimate.found(), s0 > s1);
        EXPECT_EQ(h[1].estimate.found(), s1 > s0);
      }
    }
  }
}

// infer with two objects: one entry per object per image, and CSV lines carrying each
// found object's id.
TEST_F(MultiObject, InferReportsEveryObject) {
  InferOptions o;
  o.kpn = root_ + "/kpn.cnt";
  for (int id : {3, 8}) {
    ObjectModel io;
    io.mesh_path = mesh();
    io.mesh_scale = 0.001;
    io.cullnet_weights = root_ + "/cull.cnt";
    io.obj_id = id;
    o.objects.push_back(io);
  }
  o.camera = "96,96,39.5,31.5";
  o.images = {image(0), image(1)};
  o.csv = root_ + "/multi.csv";
  o.overlay_dir = root_ + "/overlays";
  const auto all = run_infer(o);
  ASSERT_EQ(all.size(), 2u);
  size_t found = 0;
  for (const auto& j : all) {
    ASSERT_EQ(j["objects"].size(), 2u);
    EXPECT_EQ(j["objects"][0]["obj_id"], 3);
    EXPECT_EQ(j["objects"][1]["obj_id"], 8);
    EXPECT_FALSE(j["objects"][0].contains("image"));
    EXPECT_GT(j["total_ms"].get<double>(), 0);
    for (const auto& obj : j["objects"]) found += obj.contains("pose") ? 1 : 0;
  }
  EXPECT_TRUE(fs::exists(root_ + "/overlays/000000.png"));
  const std::vector<BopEstimate> bop = read_bop_csv(o.csv);
  ASSERT_EQ(bop.size(), found);
  for (const auto& b : bop) EXPECT_TRUE(b.obj_id == 3 || b.obj_id == 8);
}

}  // namespace
}  // namespace cullnet::pipeline
