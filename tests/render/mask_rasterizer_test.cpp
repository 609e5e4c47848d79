#include "render/mask_rasterizer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <vector>

#include "fixtures.h"
#include "render/primitives.h"

namespace cullnet::render {
namespace {

using testing::make_pose;
using testing::vga_camera;

const RasterMethod kMethods[] = {RasterMethod::kBatched, RasterMethod::kScanline,
                                 RasterMethod::kReference};

Mask render(const pose::Mesh& mesh, const pose::Pose& pose, RasterMethod m,
            PixelBox window = PixelBox::of_size(640, 480), double z_near = 0.01) {
  MaskRasterizer r(z_near, m);
  Mask out;
  r.rasterize(mesh, vga_camera(), pose, window, out);
  return out;
}

// Identical masks over the same window, and the kept box equals a full scan's.
void expect_same(const Mask& a, const Mask& b) {
  ASSERT_EQ(a.window, b.window);
  EXPECT_EQ(a.data, b.data);
  EXPECT_EQ(a.bbox, b.bbox);
}

TEST(MaskRasterizer, SquareFacingCameraEdgesOnPixelCentres) {
  // Half-size 0.1 m at 1 m: u in [270, 370], v in [190, 290] exactly on pixel centres.
  // Top-left rule: left and top edges in, right and bottom out -> 100 x 100.
  const pose::Mesh quad = make_grid_quad(0.1, 0.1, 3, 2);
  for (RasterMethod m : kMethods) {
    const Mask mask = render(quad, make_pose({0, 0, 0}, {0, 0, 1}), m);
    EXPECT_EQ(mask.count(), 100 * 100);
    EXPECT_EQ(mask.bbox, (PixelBox{270, 190, 370, 290}));
    EXPECT_EQ(tight_bbox(mask), mask.bbox);
  }
}

TEST(MaskRasterizer, SquareFacingCameraBetweenPixelCentres) {
  // u in [269.45, 370.55] -> columns 270..370 (101); v likewise.
  const pose::Mesh quad = make_grid_quad(0.1011, 0.1011);
  for (RasterMethod m : kMethods) {
    const Mask mask = render(quad, make_pose({0, 0, 0}, {0, 0, 1}), m);
    EXPECT_EQ(mask.count(), 101 * 101);
    EXPECT_EQ(mask.bbox, (PixelBox{270, 190, 371, 291}));
  }
}

TEST(MaskRasterizer, BoxSeenAlongAxis) {
  // Box x in [-0.1, 0.1], y in [-0.06, 0.04], z in [0.8, 1.0] seen along +z: the
  // silhouette is the near face, u in [320 - 62.5, 320 + 62.5], v in [240 - 37.5, 265].
  const pose::Mesh box = make_box({-0.1, -0.06, -0.1}, {0.1, 0.04, 0.1});
  for (RasterMethod m : kMethods) {
    const Mask mask = render(box, make_pose({0, 0, 0}, {0, 0, 0.9}), m);
    // columns 258..382 (125), rows 203..265 minus the bottom edge at 265 -> 203..264 (62)
    const double u0 = 320 - 500 * 0.1 / 0.8, u1 = 320 + 500 * 0.1 / 0.8;
    const double v0 = 240 - 500 * 0.06 / 0.8, v1 = 240 + 500 * 0.04 / 0.8;
    EXPECT_DOUBLE_EQ(u0, 257.5);
    EXPECT_DOUBLE_EQ(v1, 265.0);
    EXPECT_EQ(mask.bbox, (PixelBox{258, 203, 383, 265})) << v0;
    EXPECT_EQ(mask.count(), 125 * 62) << u1;
  }
}

// Convex hull of points (monotone chain), counter-clockwise in (x, y).
std::vector<Eigen::Vector2d> convex_hull(std::vector<Eigen::Vector2d> p) {
  std::sort(p.begin(), p.end(), [](const auto& a, const auto& b) {
    return a.x() < b.x() || (a.x() == b.x() && a.y() < b.y());
  });
  auto cross = [](const Eigen::Vector2d& o, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    return (a.x() - o.x()) * (b.y() - o.y()) - (a.y() - o.y()) * (b.x() - o.x());
  };
  std::vector<Eigen::Vector2d> h(2 * p.size());
  size_t k = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (size_t i = p.size() - 1, t = k + 1; i-- > 0;) {
    while (k >= t && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  h.resize(k - 1);
  return h;
}

TEST(MaskRasterizer, CubeMaskIsConvexHullOfProjectedCorners) {
  const pose::Mesh cube = make_box({-0.05, -0.05, -0.05}, {0.05, 0.05, 0.05});
  std::mt19937 rng(7);
  int checked = 0;
  for (int trial = 0; trial < 40 && checked < 8; ++trial) {
    const pose::Pose pose = testing::random_pose(rng, 0.6);
    // The rasteriser snaps vertices to 1/256 pixel; the hull is of the snapped corners,
    // so the comparison is exact wherever no pixel centre lies on a hull edge.
    std::vector<Eigen::Vector2d> corners;
    for (int j = 0; j < 8; ++j) {
      const Eigen::Vector2d uv =
          pose::project(vga_camera(), pose, Eigen::Vector3d(cube.vertices.col(j)));
      corners.emplace_back(raster::to_fixed(uv.x()), raster::to_fixed(uv.y()));
    }
    const std::vector<Eigen::Vector2d> hull = convex_hull(corners);
    Mask expected;
    expected.reset(PixelBox::of_size(640, 480));
    bool on_edge = false;
    for (int y = 0; y < 480 && !on_edge; ++y)
      for (int x = 0; x < 640; ++x) {
        const double px = x * double(raster::kOne), py = y * double(raster::kOne);
        bool inside = true;
        for (size_t i = 0; i < hull.size(); ++i) {
          const Eigen::Vector2d& a = hull[i];
          const Eigen::Vector2d& b = hull[(i + 1) % hull.size()];
          const double e = (b.x() - a.x()) * (py - a.y()) - (b.y() - a.y()) * (px - a.x());
          if (e == 0) on_edge = true;  // integers below 2^53: exact
          if (e <= 0) inside = false;
        }
        expected.data[y * 640 + x] = inside;
      }
    if (on_edge) continue;
    ++checked;
    for (RasterMethod m : kMethods) {
      const Mask mask = render(cube, pose, m);
      EXPECT_EQ(mask.data, expected.data) << "trial " << trial;
      EXPECT_GT(mask.count(), 1000);
    }
  }
  EXPECT_GE(checked, 6);
}

// A square split into triangles around an interior vertex at a random position.
pose::Mesh square_around(const Eigen::Vector2d& c, double h, double z) {
  pose::Mesh m;
  m.vertices.resize(3, 5);
  m.vertices.col(0) << -h, -h, z;
  m.vertices.col(1) << h, -h, z;
  m.vertices.col(2) << h, h, z;
  m.vertices.col(3) << -h, h, z;
  m.vertices.col(4) << c.x(), c.y(), z;
  m.triangles.resize(3, 4);
  for (int i = 0; i < 4; ++i) m.triangles.col(i) << 4, i, (i + 1) % 4;
  return m;
}

TEST(MaskRasterizer, TriangulationIndependentAndNoDoubleCoverage) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-0.09, 0.09);
  const pose::Pose tilted = make_pose({0.3, -0.5, 0.2}, {0.01, -0.02, 0.8});
  const Mask two = render(make_grid_quad(0.1, 0.1), tilted, RasterMethod::kScanline);
  const Mask grid = render(make_grid_quad(0.1, 0.1, 7, 5), tilted, RasterMethod::kScanline);
  EXPECT_EQ(two.data, grid.data);
  ASSERT_GT(two.count(), 10000);
  for (int trial = 0; trial < 6; ++trial) {
    const pose::Mesh fan = square_around({u(rng), u(rng)}, 0.1, 0.0);
    const Mask whole = render(fan, tilted, RasterMethod::kScanline);
    EXPECT_EQ(whole.data, two.data) << "trial " << trial;
    // Counter over the triangles rasterised one at a time: each pixel at most once.
    std::vector<int> counter(640 * 480, 0);
    for (int t = 0; t < fan.triangles.cols(); ++t)
      for (RasterMethod m : kMethods) {
        const Mask one = render(testing::single_triangle(fan, t), tilted, m);
        if (m == RasterMethod::kScanline)
          for (size_t i = 0; i < counter.size(); ++i) counter[i] += one.data[i];
      }
    EXPECT_EQ(*std::max_element(counter.begin(), counter.end()), 1);
    int64_t sum = 0;
    for (int c : counter) sum += c;
    EXPECT_EQ(sum, two.count());
  }
}

TEST(MaskRasterizer, ScanlineMatchesReferenceOnSpheres) {
  std::mt19937 rng(11);
  const pose::Mesh sphere = make_icosphere(0.06, testing::sanitized() ? 2 : 4);
  for (int trial = 0; trial < 5; ++trial) {
    const pose::Pose pose = testing::random_pose(rng, 0.3 + 0.2 * trial);
    const Mask a = render(sphere, pose, RasterMethod::kScanline);
    const Mask b = render(sphere, pose, RasterMethod::kReference);
    expect_same(a, b);
    EXPECT_EQ(tight_bbox(a), a.bbox);
  }
}

TEST(MaskRasterizer, BackFaceCullingKeepsClosedSilhouette) {
  std::mt19937 rng(5);
  const pose::Mesh sphere = make_icosphere(0.06, 3);
  const pose::Mesh box = make_box({-0.05, -0.03, -0.04}, {0.05, 0.03, 0.04});
  for (int trial = 0; trial < 4; ++trial) {
    const pose::Pose pose = testing::random_pose(rng, 0.4);
    for (const pose::Mesh* mesh : {&sphere, &box})
      for (RasterMethod m : kMethods) {
        MaskRasterizer r(0.01, m);
        Mask all, front;
        r.rasterize(*mesh, vga_camera(), pose, PixelBox::of_size(640, 480), all);
        r.set_cull_back_faces(true);
        r.rasterize(*mesh, vga_camera(), pose, PixelBox::of_size(640, 480), front);
        EXPECT_EQ(all.data, front.data);
        EXPECT_EQ(all.bbox, front.bbox);
      }
  }
  // A lone quad seen from behind disappears when culled.
  MaskRasterizer r;
  r.set_cull_back_faces(true);
  Mask mask;
  r.rasterize(make_grid_quad(0.1, 0.1), vga_camera(), make_pose({0, M_PI, 0}, {0, 0, 1}),
              PixelBox::of_size(640, 480), mask);
  EXPECT_EQ(mask.count(), 0);
  r.rasterize(make_grid_quad(0.1, 0.1), vga_camera(), make_pose({0, 0, 0}, {0, 0, 1}),
              PixelBox::of_size(640, 480), mask);
  EXPECT_EQ(mask.count(), 100 * 100);
}

TEST(MaskRasterizer, WindowIsCropOfFullMask) {
  const pose::Mesh sphere = make_icosphere(0.08, 3);
  const pose::Pose pose = make_pose({0.2, 0.1, 0}, {0.1, 0.05, 0.5});
  for (RasterMethod m : kMethods) {
    const Mask full = render(sphere, pose, m);
    const PixelBox win{300, 200, 457, 333};
    const Mask part = render(sphere, pose, m, win);
    ASSERT_EQ(part.window, win);
    for (int y = win.y0; y < win.y1; ++y)
      for (int x = win.x0; x < win.x1; ++x)
        ASSERT_EQ(part.at(x, y), full.at(x, y)) << x << "," << y;
    EXPECT_EQ(part.bbox, intersect(full.bbox, win));
    // A window that reaches beyond the image renders there too.
    const Mask wide = render(sphere, pose, m, {-50, -40, 700, 520});
    for (int y = 0; y < 480; y += 3)
      for (int x = 0; x < 640; x += 3) ASSERT_EQ(wide.at(x, y), full.at(x, y));
    MaskRasterizer r(0.01, m);
    Mask foot;
    r.rasterize_footprint(sphere, vga_camera(), pose, PixelBox::of_size(640, 480), foot);
    EXPECT_EQ(foot.bbox, full.bbox);
    EXPECT_EQ(foot.count(), full.count());
    EXPECT_LT(foot.window.width() * foot.window.height(), 640 * 480 / 4);
  }
}

TEST(MaskRasterizer, OffScreenAndBehindCameraAreEmpty) {
  const pose::Mesh sphere = make_icosphere(0.05, 2);
  for (RasterMethod m : kMethods) {
    for (const Eigen::Vector3d& t : {Eigen::Vector3d(3, 0, 1), Eigen::Vector3d(0, -2, 0.5),
                                     Eigen::Vector3d(0, 0, -1), Eigen::Vector3d(0.01, 0, -0.2)}) {
      const Mask mask = render(sphere, make_pose({0, 0, 0}, t), m);
      EXPECT_EQ(mask.count(), 0) << t.transpose();
      EXPECT_TRUE(mask.bbox.empty());
    }
    const Mask none = render(sphere, make_pose({0, 0, 0}, {0, 0, 1}), m, PixelBox{});
    EXPECT_TRUE(none.data.empty());
  }
}

TEST(MaskRasterizer, NearPlaneCrossingFloor) {
  // A floor y = 0.1 from z = -1 (behind the camera) to z = 2, x in [-1, 1]. In the image
  // it covers v - cy >= 0.1 f / 2 and |u - cx| <= 10 (v - cy) (x = (u - cx) z / f).
  pose::Mesh floor = make_grid_quad(1.0, 1.5, 4, 6);
  const pose::Pose pose = make_pose({M_PI / 2, 0, 0}, {0, 0.1, 0.5});  // quad y -> camera z
  for (RasterMethod m : kMethods) {
    const Mask mask = render(floor, pose, m);
    int checked = 0;
    for (int y = 0; y < 480; ++y)
      for (int x = 0; x < 640; ++x) {
        const double dv = y - 240.0, du = std::abs(x - 320.0);
        const double margin_v = dv - 25.0, margin_u = 10 * dv - du;
        if (std::abs(margin_v) < 0.02 || std::abs(margin_u) < 0.2) continue;
        const bool expect = margin_v > 0 && margin_u > 0;
        ASSERT_EQ(mask.at(x, y), expect) << x << "," << y;
        ++checked;
      }
    EXPECT_GT(checked, 600 * 400);
    EXPECT_GT(mask.count(), 100000);
  }
}

TEST(MaskRasterizer, BadInputThrows) {
  pose::Mesh bad = make_box({0, 0, 0}, {1, 1, 1});
  bad.triangles(1, 3) = 8;
  MaskRasterizer r;
  Mask out;
  EXPECT_THROW(r.rasterize(bad, vga_camera(), make_pose({0, 0, 0}, {0, 0, 3}),
                           PixelBox::of_size(640, 480), out),
               std::invalid_argument);
  EXPECT_THROW(MaskRasterizer(0.0), std::invalid_argument);
  pose::Mesh nan = make_box({0, 0, 0}, {1, 1, 1});
  nan.vertices(0, 0) = NAN;
  EXPECT_THROW(r.rasterize(nan, vga_camera(), make_pose({0, 0, 0}, {0, 0, 3}),
                           PixelBox::of_size(640, 480), out),
               std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::render
