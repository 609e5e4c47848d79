#include "render/renderer.h"

#include <gtest/gtest.h>

#include <random>

#include "fixtures.h"
#include "render/mask_rasterizer.h"
#include "render/primitives.h"

namespace cullnet::render {
namespace {

using testing::make_pose;
using testing::vga_camera;

// A triangle facing the camera in the plane z = 0 of its model frame.
pose::Mesh triangle(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c) {
  pose::Mesh m;
  m.vertices.resize(3, 3);
  m.vertices << a.x(), b.x(), c.x(), a.y(), b.y(), c.y(), 0, 0, 0;
  m.triangles.resize(3, 1);
  m.triangles << 0, 1, 2;
  return m;
}

RenderObject object(const pose::Mesh& mesh, const pose::Pose& pose, Eigen::Vector3f color) {
  RenderObject o;
  o.mesh = &mesh;
  o.pose = pose;
  o.material.flat_color = color;
  return o;
}

TEST(Renderer, DepthOrderingOfOverlappingTriangles) {
  const pose::Mesh t1 = triangle({-0.1, -0.1}, {0.1, -0.1}, {0.0, 0.1});
  const pose::Mesh t2 = triangle({-0.075, -0.225}, {0.225, -0.225}, {0.075, 0.075});
  Light light;  // from the camera: full diffuse on faces that face it
  light.ambient = 0.0f;
  light.diffuse = 1.0f;
  const Image bg(640, 480, 3, 9);
  Renderer r;
  for (int order = 0; order < 2; ++order) {
    // Red near (z = 1), green far (z = 1.5); t2 is 1.5 times larger, so in the image it
    // is the triangle (-25, -75) (75, -75) (25, 25) px around the centre, overlapping
    // t1's (-50, -50) (50, -50) (0, 50).
    const RenderObject red = object(t1, make_pose({0, 0, 0}, {0, 0, 1}), {1, 0, 0});
    const RenderObject green = object(t2, make_pose({0, 0, 0}, {0, 0, 1.5}), {0, 1, 0});
    std::vector<RenderObject> objs =
        order ? std::vector<RenderObject>{green, red} : std::vector<RenderObject>{red, green};
    const int ir = order ? 1 : 0, ig = 1 - ir;
    RenderResult out;
    r.render(bg, vga_camera(), objs, light, out);
    int overlap = 0, green_only = 0;
    for (int y = 0; y < 480; ++y)
      for (int x = 0; x < 640; ++x) {
        const bool in_r = out.full_masks[ir].at(x, y), in_g = out.full_masks[ig].at(x, y);
        const uint8_t* p = out.rgb.pixel(x, y);
        if (in_r) {
          ASSERT_EQ(p[0], 255);
          ASSERT_EQ(p[1], 0);
          ASSERT_TRUE(out.visible_masks[ir].at(x, y));
          ASSERT_FALSE(out.visible_masks[ig].at(x, y));
          ASSERT_NEAR(out.depth[y * 640 + x], 1.0f, 1e-6);
          overlap += in_g;
        } else if (in_g) {
          ASSERT_EQ(p[1], 255);
          ASSERT_TRUE(out.visible_masks[ig].at(x, y));
          ASSERT_NEAR(out.depth[y * 640 + x], 1.5f, 1e-6);
          ++green_only;
        } else {
          ASSERT_EQ(p[0], 9);
          ASSERT_EQ(out.object_id[y * 640 + x], -1);
        }
      }
    EXPECT_GT(overlap, 1000);
    EXPECT_GT(green_only, 1000);
  }
  // Both in one mesh, in either triangle order: the near one wins.
  for (int order = 0; order < 2; ++order) {
    pose::Mesh both;
    both.vertices.resize(3, 6);
    both.vertices.leftCols(3) = t1.vertices;
    both.vertices.rightCols(3) = t2.vertices;
    both.vertices.block(2, 3, 1, 3).setConstant(0.5);  // 0.5 m behind t1
    both.triangles.resize(3, 2);
    both.triangles.col(order) << 0, 1, 2;
    both.triangles.col(1 - order) << 3, 4, 5;
    both.colors.resize(3, 6);
    both.colors.leftCols(3).colwise() = Eigen::Vector3f(1, 0, 0);
    both.colors.rightCols(3).colwise() = Eigen::Vector3f(0, 1, 0);
    RenderObject o = object(both, make_pose({0, 0, 0}, {0, 0, 1}), {0, 0, 1});
    o.material.use_vertex_colors = true;
    RenderResult out;
    r.render(bg, vga_camera(), {o}, light, out);
    const uint8_t* p = out.rgb.pixel(320 + 15, 240);  // inside both
    EXPECT_EQ(p[0], 255);
    EXPECT_EQ(p[1], 0);
  }
}

TEST(Renderer, KnownColourUnderKnownLight) {
  const pose::Mesh quad = make_grid_quad(0.1, 0.1, 2, 2);
  const Eigen::Vector3f albedo(0.8f, 0.4f, 0.1f);
  Light light;
  light.ambient = 0.2f;
  light.diffuse = 0.6f;
  // 60 degrees off the quad's normal (0, 0, -1): n . l = 0.5 -> factor 0.5.
  light.direction = Eigen::Vector3d(std::sin(M_PI / 3), 0, -std::cos(M_PI / 3)) * 3.0;
  const Image bg(640, 480, 3, 40);
  Renderer r;
  RenderResult out;
  r.render(bg, vga_camera(), {object(quad, make_pose({0, 0, 0}, {0, 0, 1}), albedo)}, light, out);
  for (int y = 195; y < 290; y += 7)
    for (int x = 275; x < 370; x += 7) {
      const uint8_t* p = out.rgb.pixel(x, y);
      EXPECT_EQ(p[0], 102);  // 255 * 0.8 * 0.5
      EXPECT_EQ(p[1], 51);   // 255 * 0.4 * 0.5
      EXPECT_EQ(p[2], 13);   // 12.75
    }
  EXPECT_EQ(out.rgb.pixel(100, 100)[0], 40);
  EXPECT_EQ(out.full_masks[0].count(), 100 * 100);
  // The quad seen from behind is lit two-sided; a light behind it leaves ambient only.
  light.direction = {0, 0, 1};
  r.render(bg, vga_camera(), {object(quad, make_pose({0, 0, 0}, {0, 0, 1}), albedo)}, light, out);
  EXPECT_EQ(out.rgb.pixel(320, 240)[0], 41);  // 255 * 0.8 * 0.2 = 40.8
}

TEST(Renderer, PerspectiveCorrectColourAndDepth) {
  // A quad tilted 50 degrees about y, colour red = (x_model + 0.1) / 0.2 linear in 3D.
  pose::Mesh quad = make_grid_quad(0.1, 0.1);
  quad.colors.resize(3, quad.vertices.cols());
  for (int i = 0; i < quad.vertices.cols(); ++i)
    quad.colors.col(i) << static_cast<float>((quad.vertices(0, i) + 0.1) / 0.2), 0.5f, 0.0f;
  RenderObject o;
  o.mesh = &quad;
  o.pose = make_pose({0, 50 * M_PI / 180, 0}, {0, 0, 0.4});
  o.material.use_vertex_colors = true;
  Light light;
  light.ambient = 1.0f;
  light.diffuse = 0.0f;
  Renderer r;
  RenderResult out;
  r.render(Image(640, 480, 3), vga_camera(), {o}, light, out);
  const Eigen::Vector3d n = o.pose.R.col(2), c = o.pose.t;
  int checked = 0;
  for (int y = 150; y < 330; y += 9)
    for (int x = 100; x < 540; x += 9) {
      if (!out.visible_masks[0].at(x, y)) continue;
      // Ray through the pixel centre meets the plane n . (X - c) = 0.
      const Eigen::Vector3d ray((x - 320.0) / 500.0, (y - 240.0) / 500.0, 1.0);
      const double s = n.dot(c) / n.dot(ray);
      const Eigen::Vector3d X = o.pose.R.transpose() * (s * ray - c);
      const double red = 255 * (X.x() + 0.1) / 0.2;
      EXPECT_NEAR(out.depth[y * 640 + x], s, 2e-4) << x << "," << y;
      EXPECT_NEAR(out.rgb.pixel(x, y)[0], red, 1.01) << x << "," << y;
      ++checked;
    }
  EXPECT_GT(checked, 150);
}

TEST(Renderer, FullMaskEqualsMaskRasterizer) {
  std::mt19937 rng(21);
  const pose::Mesh sphere = make_icosphere(0.06, 3);
  const pose::Mesh box = make_box({-0.08, -0.03, -0.05}, {0.08, 0.03, 0.05});
  pose::Mesh floor = make_grid_quad(1.0, 1.5, 3, 3);
  MaskRasterizer rast;
  Renderer r;
  for (int trial = 0; trial < 4; ++trial) {
    std::vector<RenderObject> objs = {
        object(sphere, testing::random_pose(rng, 0.5), {0.5f, 0.5f, 0.5f}),
        object(box, testing::random_pose(rng, 0.45), {0.9f, 0.1f, 0.1f}),
        // crosses the near plane
        object(floor, make_pose({M_PI / 2, 0, 0.1 * trial}, {0, 0.1, 0.5}), {0.2f, 0.2f, 0.9f})};
    Light light;
    light.direction = {0.3, -0.5, -1};
    RenderResult out;
    r.render(Image(640, 480, 3, 128), vga_camera(), objs, light, out);
    int64_t visible_total = 0;
    for (size_t o = 0; o < objs.size(); ++o) {
      Mask m;
      rast.rasterize(*objs[o].mesh, vga_camera(), objs[o].pose, PixelBox::of_size(640, 480), m);
      EXPECT_EQ(out.full_masks[o].data, m.data) << "trial " << trial << " object " << o;
      EXPECT_EQ(out.full_masks[o].bbox, m.bbox);
      for (size_t i = 0; i < m.data.size(); ++i) ASSERT_LE(out.visible_masks[o].data[i], m.data[i]);
      visible_total += out.visible_masks[o].count();
    }
    int64_t covered = 0;
    for (int id : out.object_id) covered += id >= 0;
    EXPECT_EQ(visible_total, covered);
    EXPECT_GT(covered, 10000);
  }
}

TEST(Renderer, BadInputThrows) {
  const pose::Mesh quad = make_grid_quad(0.1, 0.1);
  Renderer r;
  RenderResult out;
  RenderObject o = object(quad, make_pose({0, 0, 0}, {0, 0, 1}), {1, 1, 1});
  EXPECT_THROW(r.render(Image(640, 480, 1), vga_camera(), {o}, Light{}, out),
               std::invalid_argument);
  Light dark;
  dark.direction.setZero();
  EXPECT_THROW(r.render(Image(640, 480, 3), vga_camera(), {o}, dark, out), std::invalid_argument);
  o.material.use_vertex_colors = true;  // the quad has none
  EXPECT_THROW(r.render(Image(640, 480, 3), vga_camera(), {o}, Light{}, out),
               std::invalid_argument);
  o.mesh = nullptr;
  EXPECT_THROW(r.render(Image(640, 480, 3), vga_camera(), {o}, Light{}, out),
               std::invalid_argument);
}

// Blinn-Phong: a quad facing the camera, lit from the camera, has n . h = 1 at the image
// centre: the highlight adds `specular` there and falls off away from it; the light's
// colour scales every term.
TEST(Renderer, SpecularHighlightAndLightColour) {
  const pose::Mesh quad = make_grid_quad(0.2, 0.2, 2, 2);
  const Eigen::Vector3f albedo(0.4f, 0.4f, 0.4f);
  Light light;
  light.ambient = 0.0f;
  light.diffuse = 0.5f;
  light.direction = {0, 0, -1};
  const Image bg(640, 480, 3, 40);
  Renderer r;
  RenderResult matte, glossy;
  const std::vector<RenderObject> objs = {object(quad, make_pose({0, 0, 0}, {0, 0, 1}), albedo)};
  r.render(bg, vga_camera(), objs, light, matte);
  light.specular = 0.5f;
  light.shininess = 100.0f;
  r.render(bg, vga_camera(), objs, light, glossy);
  const int cx = static_cast<int>(std::lround(vga_camera().cx)),
            cy = static_cast<int>(std::lround(vga_camera().cy));
  EXPECT_EQ(matte.rgb.pixel(cx, cy)[0], 51);                  // 255 * 0.4 * 0.5
  EXPECT_NEAR(glossy.rgb.pixel(cx, cy)[0], 51 + 127.5, 1.0);  // + 255 * 0.5
  // 90 px off centre (f = 500) the half vector is 5.1 degrees off n: cos^100 = 0.67 of
  // the peak.
  EXPECT_LT(glossy.rgb.pixel(cx + 90, cy)[0], glossy.rgb.pixel(cx, cy)[0] - 20);
  EXPECT_GT(glossy.rgb.pixel(cx + 90, cy)[0], matte.rgb.pixel(cx + 90, cy)[0] + 50);
  EXPECT_EQ(glossy.rgb.pixel(10, 10)[0], 40);  // background untouched
  EXPECT_EQ(glossy.full_masks[0].count(), matte.full_masks[0].count());
  // A light from behind the face gives no highlight (ambient only).
  light.direction = {0, 0, 1};
  light.ambient = 0.25f;
  r.render(bg, vga_camera(), objs, light, glossy);
  EXPECT_NEAR(glossy.rgb.pixel(cx, cy)[0], 25.5, 1.0);  // 255 * 0.4 * 0.25
  // Warm light: red up, blue down.
  light.direction = {0, 0, -1};
  light.ambient = 0;
  light.specular = 0;
  light.color = {1.5f, 1.0f, 0.5f};
  r.render(bg, vga_camera(), objs, light, glossy);
  EXPECT_NEAR(glossy.rgb.pixel(cx, cy)[0], 76.5, 1.0);  // 51 * 1.5
  EXPECT_EQ(glossy.rgb.pixel(cx, cy)[1], 51);
  EXPECT_NEAR(glossy.rgb.pixel(cx, cy)[2], 25.5, 1.0);
  light.shininess = 0;
  EXPECT_THROW(r.render(bg, vga_camera(), objs, light, glossy), std::invalid_argument);
}

// A half black, half white image with a flat grey band.
Image edge_image() {
  Image im(64, 48, 3);
  for (int y = 0; y < 48; ++y)
    for (int x = 0; x < 64; ++x)
      for (int c = 0; c < 3; ++c) im.pixel(x, y)[c] = y >= 40 ? 128 : (x < 32 ? 0 : 255);
  return im;
}

TEST(SensorEffects, BlurSoftensEdgesOnly) {
  Image im = edge_image();
  gaussian_blur(im, 0.0);
  EXPECT_EQ(im.data, edge_image().data);  // sigma 0: unchanged
  gaussian_blur(im, 1.0);
  EXPECT_GT(im.pixel(31, 10)[0], 20);   // the dark side of the edge brightens
  EXPECT_LT(im.pixel(32, 10)[0], 235);  // the bright side darkens
  EXPECT_EQ(im.pixel(5, 10)[0], 0);     // far from edges: unchanged
  EXPECT_EQ(im.pixel(60, 20)[1], 255);
  EXPECT_EQ(im.pixel(10, 45)[2], 128);
  EXPECT_THROW(gaussian_blur(im, -1), std::invalid_argument);
}

TEST(SensorEffects, NoiseIsDeterministicPerSeedWithTheGivenSigma) {
  Image a(200, 100, 3, 128), b = a, c = a;
  add_noise(a, 5.0, 11);
  add_noise(b, 5.0, 11);
  add_noise(c, 5.0, 12);
  EXPECT_EQ(a.data, b.data);
  EXPECT_NE(a.data, c.data);
  double sum = 0, sq = 0;
  for (uint8_t v : a.data) sum += v - 128.0, sq += (v - 128.0) * (v - 128.0);
  const double n = static_cast<double>(a.data.size());
  EXPECT_NEAR(sum / n, 0.0, 0.1);
  EXPECT_NEAR(std::sqrt(sq / n - (sum / n) * (sum / n)), 5.0, 0.3);  // rounding adds 1/12
  Image d(20, 10, 3, 128);
  add_noise(d, 0.0, 11);
  EXPECT_EQ(d.data, Image(20, 10, 3, 128).data);
}

TEST(SensorEffects, JpegRecompressionLosesDetail) {
  Image im = edge_image();
  add_noise(im, 20.0, 3);
  const Image noisy = im;
  jpeg_recompress(im, 0);
  EXPECT_EQ(im.data, noisy.data);
  jpeg_recompress(im, 30);
  double diff = 0;
  for (size_t i = 0; i < im.data.size(); ++i) diff += std::abs(im.data[i] - noisy.data[i]);
  EXPECT_GT(diff / static_cast<double>(im.data.size()), 2.0);
  EXPECT_THROW(jpeg_recompress(im, 101), std::invalid_argument);
}

// The composite of apply_sensor_effects: the same seed gives the same bytes; each effect
// on its own changes the image.
TEST(SensorEffects, AllTogetherDeterministic) {
  const Image src = edge_image();
  auto run = [&](SensorEffects e) {
    Image im = src;
    apply_sensor_effects(im, e);
    return im.data;
  };
  SensorEffects e;
  EXPECT_EQ(run(e), src.data);
  e.blur_sigma = 0.7, e.noise_sigma = 3, e.jpeg_quality = 80, e.seed = 5;
  EXPECT_EQ(run(e), run(e));
  SensorEffects only = {};
  only.blur_sigma = 0.7;
  EXPECT_NE(run(only), src.data);
  only = {};
  only.noise_sigma = 3;
  EXPECT_NE(run(only), src.data);
  only = {};
  only.jpeg_quality = 80;
  only.seed = 5;
  Image noisy = src;
  add_noise(noisy, 10, 1);
  Image re = noisy;
  apply_sensor_effects(re, only);
  EXPECT_NE(re.data, noisy.data);
}

}  // namespace
}  // namespace cullnet::render
