// The trained model shipped in models/cat/ (models/README.md): a regression guard, not an
// accuracy claim. The networks, the bias file and the example images (renders of the
// benchmark's test split at known poses, and 4 images without the cat, in the BOP layout)
// must load, the pose estimated in the examples must stay within a loose bound of the
// truth, and the images without the cat must give "not found"; a broken loader, a changed
// network layout or a pipeline that no longer estimates poses fails it.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <vector>

#include "data/bop.h"
#include "pipeline/kpn_proposer.h"
#include "pipeline/pose_estimator.h"
#include "pipeline/shift_views.h"
#include "pipeline/zoom_window.h"
#include "pose/bias_correction.h"
#include "pose/metrics.h"
#include "render/image.h"

namespace cullnet::pipeline {
namespace {
namespace fs = std::filesystem;

TEST(ShippedModel, EstimatesTheExamplePoses) {
  const fs::path dir = fs::path(CULLNET_SOURCE_DIR) / "models" / "cat";
  const data::Dataset ds = data::read_bop((dir / "examples").string(), "test");
  ASSERT_GE(ds.samples.size(), 8u);
  const auto& object = ds.objects.begin()->second;
  PoseEstimatorOptions eo;
  eo.k = 6;
  eo.mesh_scale = object.model_scale;
  // No bias correction: fitted on the validation images it moved the test poses away
  // (docs/accuracy.md); bias.json must still parse.
  ASSERT_NO_THROW(pose::load_bias((dir / "bias.json").string()));
  PoseEstimator estimator((dir / "kpn.cnt").string(), (dir / "cullnet.cnt").string(),
                          object.model_path, eo);
  // The file records the zoom pass's share, so the zoom pass runs by default
  // (pipeline/zoom_window.h).
  const double fill = KpnProposer((dir / "kpn.cnt").string()).trained_zoom_fill();
  EXPECT_GT(fill, 0);
  EXPECT_DOUBLE_EQ(estimator.options().zoom.fill, fill);
  std::vector<double> errors;
  int found = 0, absent = 0, absent_not_found = 0, zoomed = 0;
  for (const data::Sample& s : ds.samples) {
    const PoseEstimate e = estimator.estimate(render::load_image(s.image_path), s.K);
    if (s.instances.empty()) {  // an example without the cat: "not found" expected
      ++absent;
      absent_not_found += e.found() ? 0 : 1;
      continue;
    }
    ASSERT_EQ(s.instances.size(), 1u) << s.image_path;
    ASSERT_TRUE(e.has_pose()) << s.image_path;
    zoomed += e.best().zoomed ? 1 : 0;
    found += e.found() ? 1 : 0;
    errors.push_back(pose::reprojection_error_2d(s.K, estimator.mesh().vertices, e.best().pose,
                                                 s.instances[0].pose));
  }
  ASSERT_EQ(errors.size(), 8u);
  // The examples whose cat takes less than that share of the image are zoomed (5 of 8 with
  // this model): a zoom pass that never runs fails here.
  EXPECT_GE(zoomed, 3);
  std::sort(errors.begin(), errors.end());
  const double median = errors[errors.size() / 2];
  // Loose: on these 8 images this model's median is 3.5 px (6.1 without the zoom passes), on
  // the 500 test images 3.3 px (docs/accuracy.md); an untrained or broken pipeline is off by
  // 100 px and more.
  EXPECT_LT(median, 20.0) << "median 2D error over " << errors.size() << " examples";
  // With the default threshold this model finds 6 of the 8 and none of the 4 images
  // without the cat (docs/accuracy.md, "Not found": 97.5 % found and 93.5 % not found where
  // absent on 400 test images); two misses of the 8 and one of the 4 are allowed.
  EXPECT_GE(found, 6);
  ASSERT_EQ(absent, 4);
  EXPECT_GE(absent_not_found, 3);
}

// The first example image (the cat at a known pose), its dataset and the shipped KPN; the
// options of a KPN-only estimator of it.
struct FirstExample {
  fs::path dir = fs::path(CULLNET_SOURCE_DIR) / "models" / "cat";
  data::Dataset ds = data::read_bop((dir / "examples").string(), "test");
  render::Image img = render::load_image(ds.samples.front().image_path);
  std::string kpn_path = (dir / "kpn.cnt").string();
  const data::Sample& sample() const { return ds.samples.front(); }
  const data::ObjectInfo& object() const { return ds.objects.begin()->second; }
  PoseEstimatorOptions options() const {
    PoseEstimatorOptions o;
    o.mesh_scale = object().model_scale;
    o.use_cullnet = false;
    return o;
  }
};

// Each zoom pass cuts its window around the previous pass's best proposal: the
// estimator's proposals are the windows' hypotheses, pass by pass, on the shipped KPN
// (whose first pass gives real poses to zoom around).
TEST(ShippedModel, EachZoomPassCutsItsWindowAroundThePreviousBest) {
  const FirstExample ex;
  ASSERT_FALSE(ex.sample().instances.empty());
  const data::Sample& s = ex.sample();
  const data::ObjectInfo& object = ex.object();
  const render::Image& img = ex.img;
  const std::string& kpn_path = ex.kpn_path;
  PoseEstimatorOptions o = ex.options();
  PoseEstimator first(kpn_path, "", object.model_path, o);
  const Eigen::Matrix3Xd X = first.model_keypoints();
  KpnProposer kpn(kpn_path);
  kpn.run(img);
  std::vector<PoseHypothesis> want = kpn.hypotheses(s.K, 6, 0, X, o.refine);
  ZoomOptions zo;
  zo.fill = kpn.trained_zoom_fill();
  int windows = 0;
  for (int passes = 1; passes <= 3; ++passes) {
    // A pass whose best proposal has no pose (or needs no window) ends the passes.
    ImageWindow w;
    if (!want.empty() && want[0].valid &&
        zoom_window(want[0].keypoints, img.width, img.height, zo, &w)) {
      want = kpn.window_hypotheses(img, w, s.K, 6, 0, X, o.refine);
      ++windows;
    }
    o.zoom.passes = passes;
    o.zoom.shift_views = 1;  // the views are rebuilt in the test below
    PoseEstimator est(kpn_path, "", object.model_path, o);
    const std::vector<PoseHypothesis> got = est.propose(img, s.K, 6);
    ASSERT_EQ(got.size(), want.size()) << passes << " passes";
    for (size_t i = 0; i < got.size(); ++i)
      EXPECT_LT((got[i].keypoints - want[i].keypoints).cwiseAbs().maxCoeff(), 1e-9)
          << passes << " passes, hypothesis " << i;
  }
  EXPECT_GE(windows, 2) << "the passes must zoom at least twice to test anything";
}

// The shift views: the estimator's proposals are the last zoom pass's hypotheses, each
// averaged with its nearest counterpart among the top kShiftViewCandidates of the window
// shifted by half a cell (views 1 to 3), rebuilt here by hand on the shipped KPN, whose
// views disagree by a few pixels.
TEST(ShippedModel, ShiftViewsAverageTheLastWindowsHypotheses) {
  const FirstExample ex;
  ASSERT_FALSE(ex.sample().instances.empty());
  const data::Sample& s = ex.sample();
  const render::Image& img = ex.img;
  const std::string& kpn_path = ex.kpn_path;
  PoseEstimatorOptions o = ex.options();
  o.zoom.passes = 2;
  o.zoom.shift_views = 4;
  PoseEstimator est(kpn_path, "", ex.object().model_path, o);
  const std::vector<PoseHypothesis> got = est.propose(img, s.K, 6);

  KpnProposer kpn(kpn_path);
  const Eigen::Matrix3Xd X = est.model_keypoints();
  kpn.run(img);
  std::vector<PoseHypothesis> want = kpn.hypotheses(s.K, 6, 0, X, o.refine);
  ZoomOptions zo;
  zo.fill = kpn.trained_zoom_fill();
  ImageWindow w;
  for (int pass = 0; pass < 2; ++pass) {
    ASSERT_TRUE(want[0].valid && zoom_window(want[0].keypoints, img.width, img.height, zo, &w));
    want = kpn.window_hypotheses(img, w, s.K, 6, 0, X, o.refine);
  }
  const std::vector<PoseHypothesis> unshifted = want;
  std::vector<std::vector<PoseHypothesis>> views;
  for (int v = 1; v <= 3; ++v)
    views.push_back(kpn.window_hypotheses(img, shifted_window(w, kpn.input_size(), v), s.K,
                                          kShiftViewCandidates, 0, X, o.refine));
  const double radius = kFinestCellPx * std::max(w.width, w.height) / kpn.input_size();
  EXPECT_GE(average_shift_views(want, views, radius, s.K, X, o.refine), 3);
  ASSERT_EQ(got.size(), want.size());
  double moved = 0;
  for (size_t i = 0; i < got.size(); ++i) {
    EXPECT_LT((got[i].keypoints - want[i].keypoints).cwiseAbs().maxCoeff(), 1e-9) << i;
    EXPECT_LT((got[i].pose.t - want[i].pose.t).norm(), 1e-12) << i;
    moved = std::max(moved, (want[i].keypoints - unshifted[i].keypoints).cwiseAbs().maxCoeff());
  }
  // The views must change the keypoints to test anything (here by about a pixel).
  EXPECT_GT(moved, 0.05);
  // The views offer the same candidates whatever k is: the top 6 of 16 are the 6.
  const std::vector<PoseHypothesis> got16 = est.propose(img, s.K, 16);
  ASSERT_GE(got16.size(), got.size());
  for (size_t i = 0; i < got.size(); ++i)
    EXPECT_LT((got16[i].keypoints - got[i].keypoints).cwiseAbs().maxCoeff(), 1e-9) << i;
}

}  // namespace
}  // namespace cullnet::pipeline
