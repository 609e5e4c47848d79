#include "data/loader.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "data/bop.h"
#include "data_test_util.h"

namespace cullnet::data {
namespace {

using testing::TempDir;

class LoaderTest : public ::testing::Test {
 protected:
  void SetUp() override {
    testing::write_marker_dataset(dir_.str(), "train", kImages, 160, 120, 21);
    ds_ = read_bop(dir_.str(), "train");
  }
  static constexpr int kImages = 10;
  TempDir dir_;
  Dataset ds_;
};

LoaderOptions small_options(int workers) {
  LoaderOptions o;
  o.width = 96;
  o.height = 64;
  o.batch_size = 4;
  o.workers = workers;
  o.prefetch = 2;
  o.seed = 17;
  o.augment_options.background_probability = 1.0;
  return o;
}

std::vector<Batch> epoch_batches(Loader& loader, int epoch, int first = 0) {
  loader.start_epoch(epoch, first);
  std::vector<Batch> out;
  Batch b;
  while (loader.next(b)) out.push_back(b);
  return out;
}

void expect_same(const Batch& a, const Batch& b) {
  ASSERT_EQ(a.samples, b.samples);
  ASSERT_EQ(a.images.shape(), b.images.shape());
  for (int64_t i = 0; i < a.images.numel(); ++i) ASSERT_EQ(a.images[i], b.images[i]) << i;
  for (int64_t i = 0; i < a.masks.numel(); ++i) ASSERT_EQ(a.masks[i], b.masks[i]) << i;
  for (int n = 0; n < a.size(); ++n)
    EXPECT_EQ(a.targets[n][0].keypoints, b.targets[n][0].keypoints);
}

TEST_F(LoaderTest, ShapesAndPartialLastBatch) {
  Loader loader(ds_, small_options(2));
  EXPECT_EQ(loader.batches_per_epoch(), 3);
  const auto batches = epoch_batches(loader, 0);
  ASSERT_EQ(batches.size(), 3u);
  EXPECT_EQ(batches[0].images.shape(), (nn::Shape{4, 3, 64, 96}));
  EXPECT_EQ(batches[0].masks.shape(), (nn::Shape{4, 1, 64, 96}));
  EXPECT_EQ(batches[2].size(), 2);
  std::vector<int> seen;
  for (const Batch& b : batches) {
    for (int s : b.samples) seen.push_back(s);
    for (int64_t i = 0; i < b.images.numel(); ++i) {
      ASSERT_GE(b.images[i], 0.0f);
      ASSERT_LE(b.images[i], 1.0f);
    }
  }
  std::sort(seen.begin(), seen.end());
  for (int i = 0; i < kImages; ++i) EXPECT_EQ(seen[i], i);  // a permutation
  LoaderOptions o = small_options(1);
  o.drop_last = true;
  Loader dropping(ds_, o);
  EXPECT_EQ(epoch_batches(dropping, 0).size(), 2u);
}

// Batches depend on (seed, epoch, index) only: any worker count, and a resumed epoch.
TEST_F(LoaderTest, DeterministicAcrossWorkersAndResume) {
  Loader sync(ds_, small_options(0)), threaded(ds_, small_options(2));
  const auto a = epoch_batches(sync, 1), b = epoch_batches(threaded, 1);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) expect_same(a[i], b[i]);
  const auto resumed = epoch_batches(threaded, 1, 1);
  ASSERT_EQ(resumed.size(), 2u);
  expect_same(resumed[0], a[1]);
  EXPECT_EQ(resumed[0].index, 1);
  // Another epoch has another order.
  const auto c = epoch_batches(threaded, 2);
  std::vector<int> o1, o2;
  for (const Batch& x : a) o1.insert(o1.end(), x.samples.begin(), x.samples.end());
  for (const Batch& x : c) o2.insert(o2.end(), x.samples.begin(), x.samples.end());
  EXPECT_NE(o1, o2);
}

// Target keypoint 0 (the box centre) lands on the marker: in the mask and red in the image.
TEST_F(LoaderTest, KeypointsFollowTheAugmentation) {
  LoaderOptions o = small_options(2);
  o.augment_options.hue = 0;
  o.augment_options.background_probability = 0.5;
  o.augment_options.occlusion_probability = 0;  // occluders may hide the marker
  Loader loader(ds_, o);
  int checked = 0;
  for (int epoch = 0; epoch < 3; ++epoch) {
    for (const Batch& b : epoch_batches(loader, epoch)) {
      for (int n = 0; n < b.size(); ++n) {
        ASSERT_EQ(b.targets[n].size(), 1u);
        const ObjectTarget& t = b.targets[n][0];
        EXPECT_EQ(t.obj_id, 1);
        EXPECT_EQ(t.keypoints.cols(), 9);
        // The target's keypoints are the projections under the batch K.
        const Eigen::Matrix2Xd re =
            pose::project(b.K[n], t.pose, bbox_keypoints(ds_.objects.at(1)));
        EXPECT_LT((re - t.keypoints).cwiseAbs().maxCoeff(), 1e-9);
        const int x = static_cast<int>(std::lround(t.keypoints(0, 0)));
        const int y = static_cast<int>(std::lround(t.keypoints(1, 0)));
        if (x < 0 || y < 0 || x >= o.width || y >= o.height) continue;
        EXPECT_EQ(b.masks.at(n, 0, y, x), 1.0f);
        EXPECT_GT(b.images.at(n, 0, y, x), b.images.at(n, 1, y, x) + 0.2f);
        ++checked;
      }
    }
  }
  EXPECT_GT(checked, 20);
}

// Zoom views (probability 1): every target whose box takes less than the range's low end
// of its source image (so that its view zooms) sits in the middle of the view at a share in
// the drawn range, with the marker still under its centre keypoint and K consistent with
// the keypoints.
TEST_F(LoaderTest, ZoomViewsCentreTheObjectAtTheDrawnShare) {
  LoaderOptions o = small_options(2);
  o.augment_options.hue = 0;
  o.augment_options.occlusion_probability = 0;
  o.augment_options.zoom_view_probability = 1;
  o.augment_options.zoom_fill_min = 0.8, o.augment_options.zoom_fill_max = 0.95;
  o.augment_options.zoom_offset = 0.05;
  o.augment_options.zoom_max = 64;  // the markers are a few pixels: no clamp
  Loader loader(ds_, o);
  int checked = 0;
  for (int epoch = 0; epoch < 3; ++epoch)
    for (const Batch& b : epoch_batches(loader, epoch)) {
      for (int n = 0; n < b.size(); ++n) {
        ASSERT_EQ(b.targets[n].size(), 1u);
        const ObjectTarget& t = b.targets[n][0];
        const Eigen::Matrix2Xd re =
            pose::project(b.K[n], t.pose, bbox_keypoints(ds_.objects.at(1)));
        EXPECT_LT((re - t.keypoints).cwiseAbs().maxCoeff(), 1e-9);
        const Sample& src = ds_.samples[static_cast<size_t>(b.samples[n])];
        const Eigen::Matrix2Xd kp0 =
            pose::project(src.K, t.pose, bbox_keypoints(ds_.objects.at(1)));
        const Eigen::Vector2d e0 = kp0.rowwise().maxCoeff() - kp0.rowwise().minCoeff();
        if (std::max(e0.x() / src.width, e0.y() / src.height) >= 0.8) continue;
        const Eigen::Vector2d lo = t.keypoints.rowwise().minCoeff(),
                              hi = t.keypoints.rowwise().maxCoeff();
        const double share = std::max((hi.x() - lo.x()) / o.width, (hi.y() - lo.y()) / o.height);
        EXPECT_GE(share, 0.8 - 1e-6);
        EXPECT_LE(share, 0.95 + 1e-6);
        const Eigen::Vector2d c = 0.5 * (lo + hi);
        EXPECT_LE(std::abs(c.x() - 0.5 * (o.width - 1)), 0.05 * o.width + 1e-6);
        EXPECT_LE(std::abs(c.y() - 0.5 * (o.height - 1)), 0.05 * o.height + 1e-6);
        const int x = static_cast<int>(std::lround(t.keypoints(0, 0)));
        const int y = static_cast<int>(std::lround(t.keypoints(1, 0)));
        EXPECT_EQ(b.masks.at(n, 0, y, x), 1.0f);
        ++checked;
      }
    }
  EXPECT_GT(checked, 4);
}

// Occluders (probability 1) change the object's pixels but not K, the keypoint targets or
// the mask; probability 0 gives the batches of a loader without occlusion.
TEST_F(LoaderTest, OcclusionChangesObjectPixelsNotTargets) {
  LoaderOptions plain = small_options(0);
  plain.augment_options.occlusion_probability = 0;
  // The marker objects are only a few pixels wide: occluders the size of their box.
  plain.augment_options.occlusion_min = plain.augment_options.occlusion_max = 1.0;
  LoaderOptions occluded = plain;
  occluded.augment_options.occlusion_probability = 1;
  Loader a(ds_, plain), b(ds_, occluded);
  const std::vector<Batch> ba = epoch_batches(a, 0), bb = epoch_batches(b, 0);
  ASSERT_EQ(ba.size(), bb.size());
  int images = 0, changed_images = 0;
  for (size_t i = 0; i < ba.size(); ++i) {
    ASSERT_EQ(ba[i].samples, bb[i].samples);
    for (int n = 0; n < ba[i].size(); ++n) {
      EXPECT_EQ(ba[i].K[n].fx, bb[i].K[n].fx);
      EXPECT_EQ(ba[i].K[n].cx, bb[i].K[n].cx);
      EXPECT_EQ(ba[i].targets[n][0].keypoints, bb[i].targets[n][0].keypoints);
      int changed = 0, object = 0;
      for (int y = 0; y < plain.height; ++y)
        for (int x = 0; x < plain.width; ++x) {
          EXPECT_EQ(ba[i].masks.at(n, 0, y, x), bb[i].masks.at(n, 0, y, x));
          if (ba[i].masks.at(n, 0, y, x) == 0) continue;
          ++object;
          for (int c = 0; c < 3; ++c)
            if (ba[i].images.at(n, c, y, x) != bb[i].images.at(n, c, y, x)) {
              ++changed;
              break;
            }
        }
      if (object == 0) continue;  // shifted out of view
      ++images;
      changed_images += changed > 0;
    }
  }
  EXPECT_GT(images, 5);
  EXPECT_EQ(changed_images, images);
  LoaderOptions bad = plain;
  bad.augment_options.occlusion_probability = 1.5;
  EXPECT_THROW(Loader(ds_, bad), std::invalid_argument);
}

TEST_F(LoaderTest, BadImageIsReportedByNext) {
  const std::string bad = ds_.samples[3].image_path;
  render::save_image(bad, render::Image(20, 20, 3));  // wrong size
  LoaderOptions o = small_options(2);
  o.shuffle = false;
  Loader loader(ds_, o);
  Batch b;
  try {
    loader.next(b);
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("000003.png"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("20x20"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(loader.next(b));  // the loader goes on with the next batch
}

// Decoded images and masks are kept: a later epoch reads no file (here they are gone) and
// gives the batches that decoding again gives; with cache_bytes 0 every epoch decodes.
TEST_F(LoaderTest, KeepsDecodedImagesWithinItsBudget) {
  LoaderOptions o = small_options(2);
  Loader cached(ds_, o);
  o.cache_bytes = 0;
  Loader uncached(ds_, o);
  epoch_batches(cached, 0);  // decodes every sample once
  const auto reference = epoch_batches(uncached, 1);
  for (const Sample& s : ds_.samples) {
    std::filesystem::remove(s.image_path);
    for (const Instance& inst : s.instances) std::filesystem::remove(inst.mask_visib_path);
  }
  const auto again = epoch_batches(cached, 1);
  ASSERT_EQ(again.size(), reference.size());
  for (size_t i = 0; i < again.size(); ++i) expect_same(again[i], reference[i]);
  uncached.start_epoch(2);
  Batch b;
  EXPECT_THROW(uncached.next(b), std::runtime_error);
}

TEST_F(LoaderTest, StopsCleanlyMidEpoch) {
  for (int i = 0; i < 5; ++i) {
    Loader loader(ds_, small_options(2));
    Batch b;
    ASSERT_TRUE(loader.next(b));
  }  // destroyed with workers blocked on a full ring
}

TEST_F(LoaderTest, RejectsBadOptions) {
  LoaderOptions o = small_options(1);
  o.batch_size = 0;
  EXPECT_THROW(Loader(ds_, o), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::data
