// The trained model shipped in models/cat/ (models/README.md): a regression guard, not an
// accuracy claim. The networks, the bias file and the example images (renders of the
// benchmark's test split at known poses, in the BOP layout) must load, and the pose
// estimated in the examples must stay within a loose bound of the truth; a broken loader,
// a changed network layout or a pipeline that no longer estimates poses fails it.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <vector>

#include "data/bop.h"
#include "pipeline/pose_estimator.h"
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
  std::vector<double> errors;
  for (const data::Sample& s : ds.samples) {
    ASSERT_EQ(s.instances.size(), 1u) << s.image_path;
    const PoseEstimate e = estimator.estimate(render::load_image(s.image_path), s.K);
    ASSERT_TRUE(e.found()) << s.image_path;
    errors.push_back(pose::reprojection_error_2d(s.K, estimator.mesh().vertices, e.best().pose,
                                                 s.instances[0].pose));
  }
  std::sort(errors.begin(), errors.end());
  const double median = errors[errors.size() / 2];
  // Loose: on these 8 images this model's median is 6.9 px, on the 500 test images 9.9 px
  // (docs/accuracy.md); an untrained or broken pipeline is off by 100 px and more.
  EXPECT_LT(median, 20.0) << "median 2D error over " << errors.size() << " examples";
}

}  // namespace
}  // namespace cullnet::pipeline
