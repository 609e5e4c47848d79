// PreparedMesh (merging, closed()) and the kBatched rasteriser: bit-for-bit equal to the
// plain reference on random poses of closed, open, inconsistently wound and degenerate
// meshes, over several windows; back faces skipped only where that is proven harmless.
#include <gtest/gtest.h>

#include <random>
#include <string>
#include <vector>

#include "fixtures.h"
#include "render/mask_rasterizer.h"
#include "render/prepared_mesh.h"
#include "render/primitives.h"

namespace cullnet::render {
namespace {

using testing::make_pose;
using testing::vga_camera;

// Every triangle with its own three vertices (as assimp loads meshes with seams).
pose::Mesh triangle_soup_of(const pose::Mesh& m) {
  pose::Mesh s;
  const Eigen::Index T = m.triangles.cols();
  s.vertices.resize(3, 3 * T);
  s.triangles.resize(3, T);
  for (Eigen::Index t = 0; t < T; ++t)
    for (int k = 0; k < 3; ++k) {
      s.vertices.col(3 * t + k) = m.vertices.col(m.triangles(k, t));
      s.triangles(k, t) = static_cast<int>(3 * t + k);
    }
  return s;
}

pose::Mesh with_flipped_triangle(pose::Mesh m, int t) {
  std::swap(m.triangles(1, t), m.triangles(2, t));
  return m;
}

// A sphere plus triangles that repeat a vertex (dropped, still closed).
pose::Mesh with_repeated_vertex_triangles(pose::Mesh m) {
  const Eigen::Index T = m.triangles.cols();
  m.triangles.conservativeResize(3, T + 3);
  m.triangles.col(T) << 0, 0, 1;
  m.triangles.col(T + 1) << 2, 3, 3;
  m.triangles.col(T + 2) << 5, 4, 5;
  return m;
}

// A sphere plus a sliver of three collinear vertices and a triangle reaching behind
// its centre (both open).
pose::Mesh with_degenerate_triangles(pose::Mesh m) {
  const Eigen::Index V = m.vertices.cols(), T = m.triangles.cols();
  m.vertices.conservativeResize(3, V + 3);
  m.vertices.col(V) << -0.02, 0.01, 0.0;
  m.vertices.col(V + 1) << 0.0, 0.01, 0.0;
  m.vertices.col(V + 2) << 0.03, 0.01, 0.0;
  m.triangles.conservativeResize(3, T + 2);
  m.triangles.col(T) << static_cast<int>(V), static_cast<int>(V + 1), static_cast<int>(V + 2);
  m.triangles.col(T + 1) << 0, static_cast<int>(V + 2), 7;
  return m;
}

pose::Mesh random_triangles(std::mt19937& rng, int n) {
  std::uniform_real_distribution<double> u(-0.06, 0.06);
  pose::Mesh m;
  m.vertices.resize(3, 3 * n);
  m.triangles.resize(3, n);
  for (int i = 0; i < 3 * n; ++i) m.vertices.col(i) << u(rng), u(rng), u(rng);
  for (int t = 0; t < n; ++t) m.triangles.col(t) << 3 * t, 3 * t + 1, 3 * t + 2;
  return m;
}

struct NamedMesh {
  std::string name;
  pose::Mesh mesh;
  bool closed;
};

std::vector<NamedMesh> test_meshes() {
  std::mt19937 rng(17);
  const pose::Mesh sphere = make_icosphere(0.06, testing::sanitized() ? 2 : 3);
  const pose::Mesh box = make_box({-0.05, -0.03, -0.04}, {0.05, 0.03, 0.04});
  return {{"sphere", sphere, true},
          {"box", box, true},
          {"box as triangle soup", triangle_soup_of(box), true},
          {"sphere as triangle soup", triangle_soup_of(sphere), true},
          {"sphere with repeated-vertex triangles", with_repeated_vertex_triangles(sphere), true},
          {"open grid", make_grid_quad(0.05, 0.04, 5, 3), false},
          {"box with a flipped triangle", with_flipped_triangle(box, 5), false},
          {"sphere with degenerate triangles", with_degenerate_triangles(sphere), false},
          {"random triangles", random_triangles(rng, 60), false}};
}

TEST(PreparedMesh, ClosedAndUnbalancedEdges) {
  for (const NamedMesh& m : test_meshes())
    EXPECT_EQ(PreparedMesh(m.mesh).closed(), m.closed) << m.name;
  const pose::Mesh box = make_box({0, 0, 0}, {1, 1, 1});
  // One flipped triangle: its three edges run twice the same way.
  EXPECT_EQ(PreparedMesh(with_flipped_triangle(box, 0)).unbalanced_edges(), 3);
  // A hole (one triangle removed): its three edges are used once.
  pose::Mesh holed = box;
  holed.triangles.conservativeResize(3, 11);
  EXPECT_EQ(PreparedMesh(holed).unbalanced_edges(), 3);
  // A 5 x 3 grid: its 16 boundary edges.
  EXPECT_EQ(PreparedMesh(make_grid_quad(1, 1, 5, 3)).unbalanced_edges(), 16);
}

TEST(PreparedMesh, MergesEqualVerticesAndDropsRepeatedVertexTriangles) {
  const pose::Mesh box = make_box({0, 0, 0}, {1, 1, 1});
  const PreparedMesh soup(triangle_soup_of(box));
  EXPECT_EQ(soup.vertices().cols(), 8);
  EXPECT_EQ(soup.triangles().cols(), 12);
  EXPECT_EQ(soup.source().vertices.cols(), 36);
  pose::Mesh signed_zero = box;
  signed_zero.vertices.conservativeResize(3, 9);
  signed_zero.vertices.col(8) << -0.0, 0.0, -0.0;  // equal to vertex 0
  signed_zero.triangles(0, 0) = 8;
  EXPECT_TRUE(PreparedMesh(signed_zero).closed());
  const PreparedMesh rep(with_repeated_vertex_triangles(box));
  EXPECT_EQ(rep.triangles().cols(), 12);
  EXPECT_TRUE(rep.closed());
}

TEST(PreparedMesh, BadInputThrowsAndNamesIt) {
  pose::Mesh bad = make_box({0, 0, 0}, {1, 1, 1});
  bad.triangles(1, 3) = 8;
  try {
    PreparedMesh p(bad);
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("triangle 3"), std::string::npos) << e.what();
  }
  pose::Mesh nan = make_box({0, 0, 0}, {1, 1, 1});
  nan.vertices(1, 6) = NAN;
  try {
    PreparedMesh p(nan);
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("vertex 6"), std::string::npos) << e.what();
  }
}

TEST(PreparedMesh, PreparedFrom) {
  pose::Mesh box = make_box({0, 0, 0}, {1, 1, 1});
  const PreparedMesh p(box);
  EXPECT_TRUE(p.prepared_from(box));
  box.vertices(2, 5) += 1e-12;
  EXPECT_FALSE(p.prepared_from(box));
  box = make_box({0, 0, 0}, {1, 1, 1});
  box.triangles.conservativeResize(3, 11);
  EXPECT_FALSE(p.prepared_from(box));
}

void expect_same(const Mask& a, const Mask& b, const std::string& what) {
  ASSERT_EQ(a.window, b.window) << what;
  EXPECT_TRUE(a.data == b.data) << what << ": " << a.count() << " vs " << b.count() << " pixels";
  EXPECT_EQ(a.bbox, b.bbox) << what;
}

// Batched (auto-cull on and off, mesh or prepared overload, plain and footprint)
// against the reference and the per-triangle scanline path.
TEST(BatchedRaster, EqualsReferenceBitForBit) {
  const std::vector<NamedMesh> meshes = test_meshes();
  const std::vector<PixelBox> windows = {PixelBox::of_size(640, 480),
                                         {301, 187, 338, 210},
                                         {-50, -40, 700, 520},
                                         PixelBox::of_size(97, 61)};
  std::mt19937 rng(23);
  std::uniform_real_distribution<double> uz(0.04, 0.9);
  MaskRasterizer reference(0.01, RasterMethod::kReference), scanline(0.01, RasterMethod::kScanline);
  MaskRasterizer batched(0.01, RasterMethod::kBatched), unculled(0.01, RasterMethod::kBatched);
  unculled.set_auto_cull(false);
  const int trials = testing::sanitized() ? 3 : 8;
  int culled = 0, clipped = 0;
  Mask ref, other;
  for (const NamedMesh& m : meshes) {
    const PreparedMesh prepared(m.mesh);
    for (int trial = 0; trial < trials; ++trial) {
      // Near poses put some vertices in front of the near plane (the clipping fallback).
      const pose::Pose pose = testing::random_pose(rng, trial == 0 ? 0.04 : uz(rng));
      for (const PixelBox& w : windows) {
        const std::string what = m.name + ", trial " + std::to_string(trial) + ", window " +
                                 std::to_string(w.x0) + "," + std::to_string(w.y0);
        reference.rasterize(m.mesh, vga_camera(), pose, w, ref);
        scanline.rasterize(m.mesh, vga_camera(), pose, w, other);
        expect_same(other, ref, what + " scanline");
        batched.rasterize(m.mesh, vga_camera(), pose, w, other);
        expect_same(other, ref, what + " batched");
        culled += batched.last_culled();
        if (!m.closed) {
          EXPECT_FALSE(batched.last_culled()) << what;
        }
        batched.rasterize(prepared, vga_camera(), pose, w, other);
        expect_same(other, ref, what + " batched, prepared");
        unculled.rasterize(prepared, vga_camera(), pose, w, other);
        expect_same(other, ref, what + " batched, no culling");
        EXPECT_FALSE(unculled.last_culled());
      }
      reference.rasterize_footprint(m.mesh, vga_camera(), pose, PixelBox::of_size(640, 480), ref);
      batched.rasterize_footprint(prepared, vga_camera(), pose, PixelBox::of_size(640, 480), other);
      expect_same(other, ref, m.name + " footprint, trial " + std::to_string(trial));
      clipped += m.closed && !batched.last_culled();
    }
  }
  EXPECT_GT(culled, 0);   // the closed meshes took the culled path...
  EXPECT_GT(clipped, 0);  // ...except when cut by the near plane
}

// Cells of 1 and 1/2 pixel with vertices and edges on pixel centres: every triangle takes
// the small-triangle path and the top-left rule decides each boundary pixel, for both
// windings (seen from the front and from behind) and rotated edge directions.
TEST(BatchedRaster, SmallTrianglesOnPixelCentresFollowTopLeftRule) {
  MaskRasterizer batched, reference(0.01, RasterMethod::kReference);
  Mask mask, ref;
  for (int cells : {100, 200}) {
    // 0.2 m across at 1 m, f = 500: u in [270, 370], v in [190, 290] on pixel centres.
    const pose::Mesh quad = make_grid_quad(0.1, 0.1, cells, cells);
    for (const Eigen::Vector3d& r : {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(0, 0, M_PI / 2),
                                     Eigen::Vector3d(0, 0, M_PI), Eigen::Vector3d(0, M_PI, 0)}) {
      const pose::Pose pose = make_pose(r, {0, 0, 1});
      batched.rasterize(quad, vga_camera(), pose, PixelBox::of_size(640, 480), mask);
      reference.rasterize(quad, vga_camera(), pose, PixelBox::of_size(640, 480), ref);
      EXPECT_EQ(mask.data, ref.data) << cells << " cells, rotation " << r.transpose();
      EXPECT_EQ(mask.count(), 100 * 100) << cells << " cells, rotation " << r.transpose();
      EXPECT_EQ(mask.bbox, (PixelBox{270, 190, 370, 290}));
    }
  }
}

TEST(BatchedRaster, CullsClosedMeshesOnlyWhenNothingIsClipped) {
  const pose::Mesh sphere = make_icosphere(0.05, 3);
  MaskRasterizer r;
  Mask mask, ref;
  MaskRasterizer reference(0.01, RasterMethod::kReference);
  // In view: culled, same mask as drawing every face.
  const pose::Pose in_view = make_pose({0.3, 0.2, 0.1}, {0.01, 0, 0.4});
  r.rasterize(sphere, vga_camera(), in_view, PixelBox::of_size(640, 480), mask);
  EXPECT_TRUE(r.last_culled());
  reference.rasterize(sphere, vga_camera(), in_view, PixelBox::of_size(640, 480), ref);
  EXPECT_EQ(mask.data, ref.data);
  EXPECT_GT(mask.count(), 10000);
  r.set_auto_cull(false);
  r.rasterize(sphere, vga_camera(), in_view, PixelBox::of_size(640, 480), mask);
  EXPECT_FALSE(r.last_culled());
  r.set_auto_cull(true);
  // Camera inside the sphere: vertices behind it, not culled; every pixel is covered.
  const pose::Pose inside = make_pose({0.3, 0.2, 0.1}, {0, 0, 0});
  r.rasterize(sphere, vga_camera(), inside, PixelBox::of_size(640, 480), mask);
  EXPECT_FALSE(r.last_culled());
  EXPECT_EQ(mask.count(), 640 * 480);
  // An open quad seen from behind is drawn (forced culling would drop it).
  const pose::Mesh quad = make_grid_quad(0.1, 0.1);
  const pose::Pose behind = make_pose({0, M_PI, 0}, {0, 0, 1});
  r.rasterize(quad, vga_camera(), behind, PixelBox::of_size(640, 480), mask);
  EXPECT_FALSE(r.last_culled());
  EXPECT_EQ(mask.count(), 100 * 100);
  r.set_cull_back_faces(true);
  r.rasterize(quad, vga_camera(), behind, PixelBox::of_size(640, 480), mask);
  EXPECT_TRUE(r.last_culled());
  EXPECT_EQ(mask.count(), 0);
  // A box with a flipped face seen so that the flipped triangle faces away: culling it
  // would leave a hole; auto-cull does not.
  const pose::Mesh box = make_box({-0.05, -0.05, -0.05}, {0.05, 0.05, 0.05});
  MaskRasterizer forced;
  forced.set_cull_back_faces(true);
  MaskRasterizer automatic;
  int holes = 0;
  for (int t = 0; t < 12; ++t) {
    const pose::Mesh flipped = with_flipped_triangle(box, t);
    const pose::Pose pose = make_pose({0.4, 0.5, 0.2}, {0, 0, 0.5});
    reference.rasterize(flipped, vga_camera(), pose, PixelBox::of_size(640, 480), ref);
    automatic.rasterize(flipped, vga_camera(), pose, PixelBox::of_size(640, 480), mask);
    EXPECT_FALSE(automatic.last_culled());
    EXPECT_EQ(mask.data, ref.data) << t;
    forced.rasterize(flipped, vga_camera(), pose, PixelBox::of_size(640, 480), mask);
    holes += mask.count() < ref.count();
  }
  EXPECT_GT(holes, 0);  // the test can tell: forced culling does open holes
}

TEST(BatchedRaster, CacheFollowsChangesToTheMesh) {
  pose::Mesh box = make_box({-0.05, -0.05, -0.05}, {0.05, 0.05, 0.05});
  const pose::Pose pose = make_pose({0.4, 0.5, 0.2}, {0, 0, 0.5});
  MaskRasterizer batched, reference(0.01, RasterMethod::kReference);
  Mask a, b;
  batched.rasterize(box, vga_camera(), pose, PixelBox::of_size(640, 480), a);
  EXPECT_TRUE(batched.last_culled());
  const int64_t before = a.count();
  box.vertices.col(7) *= 1.5;  // in place: same buffers
  batched.rasterize(box, vga_camera(), pose, PixelBox::of_size(640, 480), a);
  reference.rasterize(box, vga_camera(), pose, PixelBox::of_size(640, 480), b);
  EXPECT_EQ(a.data, b.data);
  EXPECT_NE(a.count(), before);
  std::swap(box.triangles(1, 0), box.triangles(2, 0));  // now open: not culled
  batched.rasterize(box, vga_camera(), pose, PixelBox::of_size(640, 480), a);
  EXPECT_FALSE(batched.last_culled());
}

}  // namespace
}  // namespace cullnet::render
