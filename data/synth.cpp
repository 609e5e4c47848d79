#include "data/synth.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <stdexcept>

#include "data/background.h"
#include "data/bop.h"
#include "data/bop_writer.h"
#include "pose/model_info.h"
#include "render/image.h"
#include "render/renderer.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;

// A (H, W, 1) image 0/255 of a mask (whole-image window).
render::Image mask_image(const render::Mask& m, int width, int height) {
  render::Image im(width, height, 1);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) im.pixel(x, y)[0] = m.at(x, y) ? 255 : 0;
  return im;
}

void to_xywh(const render::PixelBox& b, int out[4]) {
  if (b.empty()) {
    out[0] = out[1] = out[2] = out[3] = 0;
    return;
  }
  out[0] = b.x0, out[1] = b.y0, out[2] = b.width(), out[3] = b.height();
}

constexpr uint64_t kLookStream = 0x4C4F4F4BULL;  // "LOOK"

std::string id6(int id) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%06d", id);
  return buf;
}

}  // namespace

SynthSummary synthesize(const pose::Mesh& mesh, const std::string& out_dir,
                        const SynthOptions& opt) {
  if (opt.count <= 0) throw std::invalid_argument("synth: count must be positive");
  if (!(opt.test_fraction >= 0 && opt.test_fraction <= 1))
    throw std::invalid_argument("synth: test fraction must be in [0, 1]");
  const auto start = std::chrono::steady_clock::now();
  const SynthRange range = synth_range(mesh.vertices, opt);
  const pose::ModelInfo mi = pose::compute_model_info(mesh);
  const Eigen::Vector3d centre = 0.5 * (mi.box_min + mi.box_max);
  const BackgroundSource backgrounds(opt.backgrounds);

  ObjectInfo info;
  info.id = opt.obj_id;
  info.diameter = mi.diameter;
  info.min = mi.box_min;
  info.size = mi.box_max - mi.box_min;
  info.symmetric = opt.symmetric;
  write_bop_camera(out_dir, opt.K, opt.width, opt.height);
  write_bop_models_info(out_dir, {info});
  write_ply(bop_model_path(out_dir, opt.obj_id), mesh, 1000.0);

  SynthSummary sum;
  sum.test = static_cast<int>(std::lround(opt.count * opt.test_fraction));
  sum.train = opt.count - sum.test;
  const fs::path scenes[2] = {fs::path(out_dir) / "train" / "000001",
                              fs::path(out_dir) / "test" / "000001"};
  for (int split = 0; split < 2; ++split)
    if ((split == 0 ? sum.train : sum.test) > 0)
      for (const char* sub : {"rgb", "mask", "mask_visib"})
        fs::create_directories(scenes[split] / sub);
  const std::string ext = opt.jpeg ? ".jpg" : ".png";
  render::Material material;
  material.use_vertex_colors = mesh.colors.cols() == mesh.vertices.cols() && mesh.colors.cols() > 0;
  material.flat_color = opt.color;

  // Images are independent (each draws from its own Rng), so they are rendered in
  // parallel with one renderer per thread; the files do not depend on the thread count.
  std::vector<BopFrame> frames(opt.count);
  std::exception_ptr error;
  int done = 0;
#pragma omp parallel
  {
    render::Renderer renderer;
    render::RenderResult out;
#pragma omp for schedule(dynamic)
    for (int i = 0; i < opt.count; ++i) {
      if (error) continue;
      try {
        const int split = i < sum.train ? 0 : 1;
        const int image_id = split == 0 ? i : i - sum.train;
        Rng rng(mix_seed(opt.seed, static_cast<uint64_t>(i)));
        const SynthView view = sample_view(centre, range, opt, rng);
        const render::Image background = backgrounds.sample(opt.width, opt.height, rng);
        render::RenderObject obj;
        obj.mesh = &mesh;
        obj.pose = view.pose;
        obj.material = material;
        // The look has its own stream, so views and backgrounds are those of a plain render.
        Rng look_rng(mix_seed(opt.seed, static_cast<uint64_t>(i), kLookStream));
        const SynthLook look = sample_look(opt, look_rng);
        render::Light light;
        light.direction = view.light_dir;
        light.ambient = static_cast<float>(view.ambient);
        light.diffuse = static_cast<float>(view.diffuse);
        light.specular = static_cast<float>(look.specular);
        light.shininess = static_cast<float>(look.shininess);
        light.color = look.light_color.cast<float>();
        renderer.render(background, opt.K, {obj}, light, out);
        render::SensorEffects sensor;
        sensor.blur_sigma = look.blur_sigma;
        sensor.noise_sigma = look.noise_sigma;
        sensor.jpeg_quality = look.jpeg_quality;
        sensor.seed = look.noise_seed;
        render::apply_sensor_effects(out.rgb, sensor);

        const std::string name = id6(image_id);
        const fs::path& scene = scenes[split];
        render::save_image((scene / "rgb" / (name + ext)).string(), out.rgb);
        render::save_image((scene / "mask" / (name + "_000000.png")).string(),
                           mask_image(out.full_masks[0], opt.width, opt.height));
        render::save_image((scene / "mask_visib" / (name + "_000000.png")).string(),
                           mask_image(out.visible_masks[0], opt.width, opt.height));
        BopFrame& f = frames[i];
        f.image_id = image_id;
        f.K = opt.K;
        BopFrame::Gt gt;
        gt.obj_id = opt.obj_id;
        gt.pose = view.pose;
        to_xywh(out.full_masks[0].bbox, gt.bbox_obj);
        to_xywh(out.visible_masks[0].bbox, gt.bbox_visib);
        gt.px_count_all = static_cast<int>(out.full_masks[0].count());
        gt.px_count_visib = static_cast<int>(out.visible_masks[0].count());
        f.gts.push_back(gt);
      } catch (...) {
#pragma omp critical(cullnet_synth_error)
        if (!error) error = std::current_exception();
      }
#pragma omp critical(cullnet_synth_progress)
      {
        ++done;
        if (opt.progress && omp_get_thread_num() == 0 && done < opt.count)
          opt.progress(done, opt.count);
      }
    }
  }
  if (error) std::rethrow_exception(error);
  if (opt.progress) opt.progress(opt.count, opt.count);
  const std::vector<BopFrame> train(frames.begin(), frames.begin() + sum.train);
  const std::vector<BopFrame> test(frames.begin() + sum.train, frames.end());
  if (!train.empty()) write_bop_scene(scenes[0].string(), train);
  if (!test.empty()) write_bop_scene(scenes[1].string(), test);
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return sum;
}

}  // namespace cullnet::data
