// A short version of the whole pipeline on tiny data: train CullNet on a KPN's proposals,
// fit the bias correction, evaluate every selection method and check that the report's
// files are written and its metrics computed (no accuracy thresholds: that is the demo's job).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <sstream>
#include <string>
#include <vector>

#include "data/bop.h"
#include "pipeline/bop_csv.h"
#include "pipeline/evaluate.h"
#include "pipeline/train_cull.h"
#include "pose/bias_correction.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

TEST(ShortPipeline, TrainCullBiasEvalWriteTheReport) {
  const std::string root = test::scratch_dir("short");
  const auto d = test::make_tiny_dataset(root + "/data", {{"train", 3}, {"test", 3}}, 64, 64, 11);
  test::write_box_kpn(root + "/kpn.cnt", d);

  CullTrainOptions co;
  co.dataset = root + "/data";
  co.kpn_weights = root + "/kpn.cnt";
  co.out_dir = root + "/cull";
  co.width = 1.0 / 32, co.patch_size = 32, co.k = 2, co.batch_size = 4, co.epochs = 1;
  co.progress = false;
  const CullTrainResult cr = train_cull(co);
  ASSERT_TRUE(cr.finished);

  BiasOptions bo;
  bo.dataset = root + "/data";
  bo.kpn = co.kpn_weights;
  bo.cullnet = cr.weights_path;
  bo.k = 2;
  bo.out = root + "/bias.json";
  const double z = compute_bias(bo).z_offset;
  EXPECT_TRUE(std::isfinite(z));
  EXPECT_DOUBLE_EQ(pose::load_bias(bo.out).z_offset, z);

  EvalOptions eo;
  eo.dataset = root + "/data";
  eo.kpn = co.kpn_weights;
  eo.cullnet = cr.weights_path;
  eo.bias_file = bo.out;
  eo.ks = {1, 3};
  eo.out_dir = root + "/report";
  eo.learning_curves = {co.out_dir + "/cullnet_log.jsonl"};
  eo.ransac.iterations = 10;
  eo.overlays = 2;
  eo.progress = false;
  const auto m = evaluate(eo);
  EXPECT_EQ(m["images"], 3);
  // argmax, cullnet x 2 k, ransac x 2 k, oracle x 2 k; each with and without bias
  // correction.
  ASSERT_EQ(m["results"].size(), 14u);
  // The oracle picks, among the same top k, the proposal nearest the truth: at every 2D
  // threshold it is at least as good as CullNet's pick and (k >= 1) the argmax.
  auto row = [&](const std::string& method, int k, bool bias) {
    for (const auto& r : m["results"])
      if (r["method"] == method && r["k"] == k && r["bias_correction"] == bias) return r;
    ADD_FAILURE() << "no row " << method << " k " << k;
    return m["results"][0];
  };
  for (int k : {1, 3}) {
    const auto oracle = row("oracle", k, false), cull = row("cullnet", k, false);
    const auto argmax = row("kpn-argmax", 1, false);
    for (size_t t = 0; t < 41; ++t) {
      EXPECT_GE(oracle["curve_2d"]["accuracy"][t].get<double>(),
                cull["curve_2d"]["accuracy"][t].get<double>())
          << "k " << k << " " << t << " px";
      EXPECT_GE(oracle["curve_2d"]["accuracy"][t].get<double>(),
                argmax["curve_2d"]["accuracy"][t].get<double>())
          << "k " << k << " " << t << " px";
    }
  }
  EXPECT_EQ(row("oracle", 1, false)["median_2d_px"], row("kpn-argmax", 1, false)["median_2d_px"]);
  // Detection: every image has the object, so only the found share is measured.
  EXPECT_EQ(m["detection"]["images_with_object"], 3);
  EXPECT_EQ(m["detection"]["images_without_object"], 0);
  EXPECT_FALSE(m["detection"].contains("best_threshold"));
  // The latency's stages add up to it.
  double stages = 0;
  for (const auto& [name, ms] : m["mean_stage_ms"].items()) stages += ms.get<double>();
  EXPECT_EQ(m["mean_stage_ms"].size(), 7u);
  EXPECT_NEAR(stages, m["mean_latency_ms"].get<double>(),
              1e-9 * (1 + m["mean_latency_ms"].get<double>()));
  EXPECT_GT(m["mean_stage_ms"]["kpn"].get<double>(), 0);
  // The argmax's cell against the responsible one: three groups that count every image.
  ASSERT_EQ(m["argmax_cell"].size(), 3u);
  int counted = 0;
  for (const auto& g : m["argmax_cell"]) counted += g["images"].get<int>();
  EXPECT_EQ(counted, 3);
  for (const auto& r : m["results"]) {
    for (const char* key :
         {"acc_2d_5px", "acc_2d_10px", "acc_2d_20px", "acc_add_10", "acc_add_30", "acc_5cm5deg"}) {
      EXPECT_GE(r[key].get<double>(), 0) << r["method"];
      EXPECT_LE(r[key].get<double>(), 1) << r["method"];
    }
    // The looser thresholds are points of the accuracy curve (1 px steps from 0).
    ASSERT_EQ(r["curve_2d"]["accuracy"].size(), 41u);
    EXPECT_DOUBLE_EQ(r["acc_2d_10px"].get<double>(), r["curve_2d"]["accuracy"][10].get<double>());
    EXPECT_DOUBLE_EQ(r["acc_2d_20px"].get<double>(), r["curve_2d"]["accuracy"][20].get<double>());
    EXPECT_LE(r["acc_2d_5px"].get<double>(), r["acc_2d_10px"].get<double>());
    EXPECT_LE(r["acc_add_10"].get<double>(), r["acc_add_30"].get<double>());
    // The median splits the images: at least half within it, at most half below it.
    if (!r["median_2d_px"].is_null()) {
      const double med = r["median_2d_px"].get<double>();
      const auto& th = r["curve_2d"]["thresholds_px"];
      const auto& acc = r["curve_2d"]["accuracy"];
      for (size_t i = 0; i < th.size(); ++i) {
        if (th[i].get<double>() > med) {
          EXPECT_GE(acc[i].get<double>(), 0.5) << th[i];
        } else if (th[i].get<double>() < med) {
          EXPECT_LE(acc[i].get<double>(), 0.5) << th[i];
        }
      }
    }
  }
  EXPECT_GT(m["confidence_correlation"]["proposals"].get<int>(), 0);
  for (const char* f :
       {"metrics.md", "metrics.json", "curve_2d.svg", "curve_add.svg", "confidence_scatter.svg",
        "learning_cullnet.svg", "index.html", "results.csv", "proposals.csv"})
    EXPECT_TRUE(fs::exists(eo.out_dir + "/" + f)) << f;
  // index.html: every file it references exists, and it references the plots, the
  // learning curve and both overlays; its table is the metrics table.
  {
    std::ifstream in(eo.out_dir + "/index.html");
    const std::string html((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    int refs = 0, overlays = 0;
    for (size_t at = html.find("src=\""); at != std::string::npos;
         at = html.find("src=\"", at + 1)) {
      const size_t end = html.find('"', at + 5);
      ASSERT_NE(end, std::string::npos);
      const std::string file = html.substr(at + 5, end - at - 5);
      EXPECT_TRUE(fs::is_regular_file(eo.out_dir + "/" + file)) << file;
      ++refs;
      if (file.rfind("overlays/", 0) == 0) ++overlays;
    }
    EXPECT_EQ(refs, 4 + 2);
    EXPECT_EQ(overlays, 2);
    EXPECT_NE(html.find("<th>method</th>"), std::string::npos);
    EXPECT_NE(html.find("<td>kpn-argmax</td>"), std::string::npos);
  }
  EXPECT_EQ(
      std::distance(fs::directory_iterator(eo.out_dir + "/overlays"), fs::directory_iterator()), 2);
  // results.csv (BOP's format): one line per image with a pose, the split's ids, the
  // object's id, the bias-corrected CullNet pick.
  {
    const std::vector<BopEstimate> bop = read_bop_csv(eo.out_dir + "/results.csv");
    const data::Dataset ds = data::read_bop(eo.dataset, "test");
    EXPECT_GE(bop.size(), 1u);
    EXPECT_LE(bop.size(), ds.samples.size());
    for (const BopEstimate& b : bop) {
      size_t same = 0;
      for (const data::Sample& s : ds.samples)
        same += s.scene_id == b.scene_id && s.image_id == b.im_id ? 1 : 0;
      EXPECT_EQ(same, 1u) << b.scene_id << "/" << b.im_id;
      EXPECT_EQ(b.obj_id, ds.objects.begin()->first);
      EXPECT_GE(b.score, 0);
      EXPECT_LE(b.score, 1);
      EXPECT_GT(b.time, 0);
    }
  }
  // proposals.csv: every valid proposal of the correlation figures, ranked from 0 per image;
  // the rank-0 lines give the KPN argmax's row of the table.
  {
    std::ifstream in(eo.out_dir + "/proposals.csv");
    std::string line;
    ASSERT_TRUE(std::getline(in, line));
    EXPECT_EQ(line,
              "scene_id,im_id,rank,valid,kpn_confidence,cullnet_confidence,true_confidence,"
              "error_2d_px");
    int valid = 0, first = 0, first_within_5 = 0;
    while (std::getline(in, line)) {
      std::stringstream ss(line);
      std::vector<std::string> f;
      for (std::string c; std::getline(ss, c, ',');) f.push_back(c);
      ASSERT_EQ(f.size(), 8u) << line;
      EXPECT_GE(std::stoi(f[0]), 0) << line;  // the split's BOP ids
      EXPECT_GE(std::stoi(f[1]), 0) << line;
      const int rank = std::stoi(f[2]);
      if (f[3] == "1") {
        ++valid;
        EXPECT_GE(std::stod(f[6]), 0) << line;
        EXPECT_LE(std::stod(f[6]), 1) << line;
        EXPECT_GE(std::stod(f[7]), 0) << line;
      }
      if (rank == 0) {
        ++first;
        first_within_5 += f[3] == "1" && std::stod(f[7]) < 5 ? 1 : 0;
      }
    }
    EXPECT_EQ(valid, m["confidence_correlation"]["proposals"].get<int>());
    EXPECT_EQ(first, 3);
    EXPECT_DOUBLE_EQ(row("kpn-argmax", 1, false)["acc_2d_5px"].get<double>(), first_within_5 / 3.0);
  }
  std::ifstream md(eo.out_dir + "/metrics.md");
  std::string header;
  std::getline(md, header);
  EXPECT_NE(header.find("ADD(-S)"), std::string::npos);

  eo.ks = {0};
  EXPECT_THROW(evaluate(eo), std::invalid_argument);
  eo.ks = {1};
  eo.split = "no-such-split";
  EXPECT_ANY_THROW(evaluate(eo));
  fs::remove_all(root);
}

}  // namespace
}  // namespace cullnet::pipeline
