#include "data/augment.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>

#include "data/dataset.h"
#include "data_test_util.h"

namespace cullnet::data {
namespace {

TEST(Augment, TransformOfIntrinsicsMatchesTransformOfPixels) {
  const pose::Intrinsics K{572.4, 573.6, 325.3, 242.0};
  pose::Pose p;
  p.t = Eigen::Vector3d(0.05, -0.02, 0.7);
  Rng rng(3);
  for (int i = 0; i < 20; ++i) {
    const AugmentParams a = sample_augment(640, 480, {}, rng);
    const ImageTransform T =
        compose(resize_transform(640, 480, 416, 416), jitter_transform(640, 480, a));
    const Eigen::Vector3d X(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1));
    const Eigen::Vector2d via_pixels = T.apply(pose::project(K, p, X));
    const Eigen::Vector2d via_K = pose::project(T.apply(K), p, X);
    EXPECT_LT((via_pixels - via_K).norm(), 1e-9);
  }
}

TEST(Augment, ParametersStayInTheirRanges) {
  Rng rng(11);
  AugmentOptions opt;
  for (int i = 0; i < 200; ++i) {
    const AugmentParams a = sample_augment(100, 50, opt, rng);
    EXPECT_GE(a.scale, 0.8);
    EXPECT_LE(a.scale, 1.2);
    EXPECT_LE(std::abs(a.shift_x), 20.0);
    EXPECT_LE(std::abs(a.shift_y), 10.0);
    EXPECT_LE(std::abs(a.dhue), 0.1);
    EXPECT_GE(a.sat, 1 / 1.5 - 1e-12);
    EXPECT_LE(a.sat, 1.5);
    EXPECT_GE(a.exposure, 1 / 1.5 - 1e-12);
    EXPECT_LE(a.exposure, 1.5);
  }
}

// A zoom view maps the object's keypoint box to the middle of the view (within the drawn
// offset) at a share of the view in the drawn range: the window the zoom pass of inference
// cuts (pipeline/zoom_window.h). A box that fills the range already gives no zoom view.
TEST(Augment, ZoomViewCentresTheBoxAtTheDrawnShare) {
  Rng rng(5);
  AugmentOptions opt;
  opt.zoom_fill_min = 0.3, opt.zoom_fill_max = 0.5, opt.zoom_offset = 0.05;
  const Eigen::Vector2d lo(40, 150), hi(104, 180);  // shares 0.2 and 0.125 of 320 x 240
  for (int i = 0; i < 100; ++i) {
    AugmentParams p = sample_augment(320, 240, opt, rng);
    ASSERT_TRUE(zoom_view(320, 240, lo, hi, opt, rng, p));
    const ImageTransform T = jitter_transform(320, 240, p);
    const Eigen::Vector2d a = T.apply(lo), b = T.apply(hi);
    const double share = std::max((b.x() - a.x()) / 320, (b.y() - a.y()) / 240);
    EXPECT_GE(share, 0.3 - 1e-9);
    EXPECT_LE(share, 0.5 + 1e-9);
    const Eigen::Vector2d c = 0.5 * (a + b);
    EXPECT_LE(std::abs(c.x() - 159.5), 0.05 * 320 + 1e-9);
    EXPECT_LE(std::abs(c.y() - 119.5), 0.05 * 240 + 1e-9);
    EXPECT_NEAR(p.scale, share / 0.2, 1e-9);  // the width's share decides here
  }
  AugmentParams p;
  EXPECT_FALSE(zoom_view(320, 240, Eigen::Vector2d(0, 0), Eigen::Vector2d(200, 10), opt, rng, p));
  EXPECT_EQ(p.scale, 1);
  // A tiny box zooms at most zoom_max.
  ASSERT_TRUE(zoom_view(320, 240, Eigen::Vector2d(10, 10), Eigen::Vector2d(11, 11), opt, rng, p));
  EXPECT_DOUBLE_EQ(p.scale, opt.zoom_max);
}

TEST(Augment, ColorJitter) {
  render::Image im(3, 1, 3);
  im.data = {200, 20, 20, 20, 200, 20, 90, 90, 90};
  render::Image same = im;
  color_jitter(same, 0, 1, 1);
  EXPECT_EQ(same.data, im.data);
  render::Image hue = im;
  color_jitter(hue, 1.0 / 3.0, 1, 1);  // red -> green, green -> blue, grey stays
  EXPECT_EQ(std::vector<uint8_t>(hue.data.begin(), hue.data.end()),
            (std::vector<uint8_t>{20, 200, 20, 20, 20, 200, 90, 90, 90}));
  render::Image grey = im;
  color_jitter(grey, 0, 0, 1);  // no saturation: max channel everywhere
  for (uint8_t v : std::vector<uint8_t>(grey.data.begin(), grey.data.begin() + 3))
    EXPECT_EQ(v, 200);
  render::Image dark = im;
  color_jitter(dark, 0, 1, 0.5);
  EXPECT_EQ(dark.data[0], 100);
  EXPECT_EQ(dark.data[1], 10);
}

// A marker at the projection of a 3D point: after augmentation the transformed keypoint
// (from the new K) still falls on the marker's pixels in the output image and mask.
TEST(Augment, KeypointStaysOnTheMarker) {
  const int W = 160, H = 120;
  const pose::Intrinsics K{150, 150, 80, 60};
  Rng rng(5);
  AugmentOptions opt;
  opt.background_probability = 1.0;
  opt.occlusion_probability = 0;  // an occluder may hide the marker (Occlusion tests below)
  const BackgroundSource procedural;
  for (int trial = 0; trial < 30; ++trial) {
    pose::Pose p;
    p.t = Eigen::Vector3d(rng.uniform(-0.1, 0.1), rng.uniform(-0.08, 0.08), 0.6);
    const Eigen::Vector3d X(0.01, 0.02, 0.0);
    const Eigen::Vector2d uv = pose::project(K, p, X);
    render::Image im(W, H, 3, 128), mask(W, H, 1, 0);
    const int cx = static_cast<int>(std::lround(uv.x())),
              cy = static_cast<int>(std::lround(uv.y()));
    for (int y = cy - 4; y <= cy + 4; ++y)
      for (int x = cx - 4; x <= cx + 4; ++x) {
        uint8_t* px = im.pixel(x, y);
        px[0] = 255, px[1] = 0, px[2] = 0;
        mask.pixel(x, y)[0] = 255;
      }
    AugmentParams a = sample_augment(W, H, opt, rng);
    a.dhue = 0;  // keep red red so that the colour can be checked too
    render::Image out, out_mask;
    const ImageTransform T = augment(im, mask, 96, 80, a, opt, &procedural, rng, out, out_mask);
    const Eigen::Vector2d k = pose::project(T.apply(K), p, X);
    const int kx = static_cast<int>(std::lround(k.x())), ky = static_cast<int>(std::lround(k.y()));
    if (kx < 0 || ky < 0 || kx >= 96 || ky >= 80) continue;  // shifted out of view
    EXPECT_EQ(out_mask.pixel(kx, ky)[0], 255) << "trial " << trial;
    const uint8_t* px = out.pixel(kx, ky);
    EXPECT_GT(px[0], 2 * std::max(px[1], px[2]) + 40) << "trial " << trial;
  }
}

TEST(Augment, DeterministicForASeed) {
  render::Image im(64, 48, 3), mask(64, 48, 1);
  Rng fillrng(1);
  for (auto& v : im.data) v = static_cast<uint8_t>(fillrng.below(256));
  for (int y = 10; y < 30; ++y)
    for (int x = 20; x < 40; ++x) mask.pixel(x, y)[0] = 255;
  AugmentOptions opt;
  opt.background_probability = 1.0;
  const BackgroundSource bg;
  auto run = [&](uint64_t seed) {
    Rng rng(seed);
    const AugmentParams a = sample_augment(64, 48, opt, rng);
    render::Image out, out_mask;
    augment(im, mask, 32, 32, a, opt, &bg, rng, out, out_mask);
    return out.data;
  };
  EXPECT_EQ(run(42), run(42));
  EXPECT_NE(run(42), run(43));
}

TEST(Augment, ReplaceBackgroundKeepsMaskedPixels) {
  render::Image im(4, 1, 3, 10), mask(4, 1, 1, 0), bg(4, 1, 3, 200);
  mask.data[1] = 255;
  replace_background(im, mask, bg);
  EXPECT_EQ(im.pixel(0, 0)[0], 200);
  EXPECT_EQ(im.pixel(1, 0)[0], 10);
  EXPECT_THROW(replace_background(im, render::Image(3, 1, 1), bg), std::invalid_argument);
}

TEST(Background, ProceduralKindsDifferAndAreDeterministic) {
  for (int kind = 0; kind < 3; ++kind) {
    Rng a(9), b(9);
    const render::Image x = procedural_background(50, 40, static_cast<ProceduralKind>(kind), a);
    const render::Image y = procedural_background(50, 40, static_cast<ProceduralKind>(kind), b);
    EXPECT_EQ(x.data, y.data);
    ASSERT_EQ(x.width, 50);
    ASSERT_EQ(x.channels, 3);
    int lo = 255, hi = 0;  // not a flat colour
    for (uint8_t v : x.data) lo = std::min<int>(lo, v), hi = std::max<int>(hi, v);
    EXPECT_GT(hi - lo, 10) << "kind " << kind;
  }
  EXPECT_THROW(BackgroundSource("/nonexistent-folder-for-test"), DataError);
}

// A (w, h) image of random colours saved at `path`.
void write_random_image(const std::filesystem::path& path, int w, int h, uint64_t seed) {
  render::Image im(w, h, 3);
  Rng rng(seed);
  for (auto& v : im.data) v = static_cast<uint8_t>(rng.below(256));
  std::filesystem::create_directories(path.parent_path());
  render::save_image(path.string(), im);
}

void write_bytes(const std::filesystem::path& path, const std::string& bytes) {
  std::filesystem::create_directories(path.parent_path());
  std::ofstream(path, std::ios::binary) << bytes;
}

// Wallpaper packages nest folders and link one photo under several names; a broken file
// must not stop training.
TEST(Background, ReadsAFolderTreeAndSkipsWhatDoesNotDecode) {
  namespace fs = std::filesystem;
  testing::TempDir dir;
  const fs::path root = dir.path();
  write_random_image(root / "a" / "one.png", 40, 30, 1);
  write_random_image(root / "a" / "b" / "c" / "two.jpg", 50, 20, 2);
  write_random_image(root / "THREE.PNG", 30, 30, 3);
  write_bytes(root / "a" / "garbage.jpg", "this is not an image");
  // A valid PNG signature with nothing after it: recognised, then fails to decode.
  write_bytes(root / "b" / "truncated.png", std::string("\x89PNG\r\n\x1a\n", 8) + "xx");
  write_bytes(root / "notes.txt", "not an image extension");
  fs::create_symlink(root / "a" / "one.png", root / "b" / "one_link.png");
  const BackgroundSource src(root.string());
  std::vector<std::string> names;
  for (const std::string& f : src.files()) names.push_back(fs::path(f).filename().string());
  EXPECT_EQ(names, (std::vector<std::string>{"THREE.PNG", "two.jpg", "one.png", "truncated.png"}));
  EXPECT_EQ(src.image(3), nullptr);  // truncated: skipped at decode time
  ASSERT_NE(src.image(0), nullptr);
  EXPECT_EQ(src.image(0)->width, 30);
  EXPECT_EQ(src.image(0), src.image(0));  // cached
  // Sampling never returns the undecodable file and is deterministic for the Rng.
  Rng a(7), b(7);
  for (int k = 0; k < 20; ++k) {
    const render::Image x = src.sample(16, 12, a), y = src.sample(16, 12, b);
    ASSERT_EQ(x.width, 16);
    ASSERT_EQ(x.data, y.data);
  }
  // Several folders separated by ':'.
  EXPECT_EQ(BackgroundSource((root / "a").string() + ":" + (root / "b").string()).num_files(), 3u);
  // Nothing decodable: an error naming the folder.
  testing::TempDir bad;
  write_bytes(bad.path() / "x" / "garbage.png", "nope");
  EXPECT_THROW(BackgroundSource(bad.str()), DataError);
  testing::TempDir truncated;
  write_bytes(truncated.path() / "t.png", std::string("\x89PNG\r\n\x1a\n", 8));
  const BackgroundSource only_truncated(truncated.str());
  Rng r(1);
  EXPECT_THROW(only_truncated.sample(8, 8, r), DataError);
}

TEST(Background, DownscalesBigImagesOnLoad) {
  testing::TempDir dir;
  render::Image big(400, 100, 3);
  for (int y = 0; y < 100; ++y)
    for (int x = 0; x < 400; ++x) {
      uint8_t* p = big.pixel(x, y);
      p[0] = x < 200 ? 0 : 200, p[1] = 100, p[2] = static_cast<uint8_t>((x + y) % 2 ? 250 : 50);
    }
  render::save_image((dir.path() / "big.png").string(), big);
  BackgroundLimits limits;
  limits.max_side = 100;
  const BackgroundSource src(dir.str(), limits);
  const auto im = src.image(0);
  ASSERT_NE(im, nullptr);
  EXPECT_EQ(im->width, 100);
  EXPECT_EQ(im->height, 25);
  // Area average: the checkerboard in blue averages to 150, the halves keep their red.
  EXPECT_EQ(im->pixel(10, 10)[0], 0);
  EXPECT_EQ(im->pixel(90, 10)[0], 200);
  EXPECT_EQ(im->pixel(50, 12)[1], 100);
  EXPECT_NEAR(im->pixel(30, 12)[2], 150, 1);
  // Past the cache's budget images are decoded each time, with the same result.
  limits.cache_bytes = 0;
  const BackgroundSource uncached(dir.str(), limits);
  EXPECT_EQ(uncached.image(0)->data, im->data);
  EXPECT_NE(uncached.image(0), uncached.image(0));
}

// A red square object (mask) on grey: occluders change pixels inside the object's box and
// nothing outside their own extent; with probability 0 nothing changes.
TEST(Occlusion, PastesOverTheObjectOnly) {
  render::Image im(64, 64, 3, 128), mask(64, 64, 1, 0);
  for (int y = 20; y < 44; ++y)
    for (int x = 16; x < 48; ++x) {
      uint8_t* p = im.pixel(x, y);
      p[0] = 220, p[1] = 10, p[2] = 10;
      mask.pixel(x, y)[0] = 255;
    }
  AugmentOptions opt;
  opt.background_probability = 0;
  opt.hue = 0, opt.saturation = 1, opt.exposure = 1, opt.jitter = 0;
  const BackgroundSource procedural;
  int occluded_trials = 0;
  for (int trial = 0; trial < 20; ++trial) {
    for (double prob : {0.0, 1.0}) {
      opt.occlusion_probability = prob;
      Rng rng(100 + trial);
      const AugmentParams a = sample_augment(64, 64, opt, rng);
      EXPECT_EQ(a.occlude, prob == 1.0);
      render::Image out, out_mask;
      const ImageTransform T = augment(im, mask, 64, 64, a, opt, &procedural, rng, out, out_mask);
      EXPECT_EQ(T.sx, 1.0);
      EXPECT_EQ(T.bx, 0.0);
      EXPECT_EQ(out_mask.data, mask.data);  // the object's mask is kept
      int changed_inside = 0;
      for (int y = 20; y < 44; ++y)
        for (int x = 16; x < 48; ++x)
          changed_inside += !std::equal(out.pixel(x, y), out.pixel(x, y) + 3, im.pixel(x, y));
      if (prob == 0) {
        EXPECT_EQ(out.data, im.data);
      } else {
        // An occluder of >= 10 % of the box is centred in it (part may hang outside).
        EXPECT_GT(changed_inside, 10) << "trial " << trial;
        ++occluded_trials;
      }
    }
  }
  EXPECT_EQ(occluded_trials, 20);
  // No mask, no occluders.
  render::Image copy = im;
  Rng rng(1);
  paste_occluders(copy, render::Image(64, 64, 1, 0), opt, &procedural, rng);
  EXPECT_EQ(copy.data, im.data);
  opt.occlusion_min = 0.6, opt.occlusion_max = 0.5;
  EXPECT_THROW(paste_occluders(copy, mask, opt, &procedural, rng), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::data
