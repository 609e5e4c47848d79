#include "data/bop_writer.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Millimetres rounded to 1e-6 mm so the files are short and identical across runs.
double mm(double metres) {
  return std::round(metres * 1e9) * 1e-6;
}

json bbox(const int b[4]) {
  return json::array({b[0], b[1], b[2], b[3]});
}

}  // namespace

void write_text_file(const std::string& path, const std::string& text) {
  const fs::path p(path);
  if (p.has_parent_path()) fs::create_directories(p.parent_path());
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw DataError(tmp + ": cannot open for writing");
    out << text;
    out.flush();
    if (!out) throw DataError(tmp + ": write failed");
  }
  std::error_code ec;
  fs::rename(tmp, p, ec);
  if (ec) throw DataError(path + ": cannot rename temporary file (" + ec.message() + ")");
}

void write_bop_camera(const std::string& root, const pose::Intrinsics& K, int width, int height) {
  json j = {{"cx", K.cx}, {"cy", K.cy},       {"depth_scale", 1.0}, {"fx", K.fx},
            {"fy", K.fy}, {"height", height}, {"width", width}};
  write_text_file((fs::path(root) / "camera.json").string(), j.dump(2) + "\n");
}

void write_bop_models_info(const std::string& root, const std::vector<ObjectInfo>& objects) {
  json j = json::object();
  for (const ObjectInfo& o : objects) {
    json e = {{"diameter", mm(o.diameter)}, {"min_x", mm(o.min.x())},   {"min_y", mm(o.min.y())},
              {"min_z", mm(o.min.z())},     {"size_x", mm(o.size.x())}, {"size_y", mm(o.size.y())},
              {"size_z", mm(o.size.z())}};
    // A flagged-symmetric object is written with a continuous symmetry about its z axis
    // (the reader only needs "has a symmetry"; the axis is the generator's convention).
    if (o.symmetric)
      e["symmetries_continuous"] = json::array({{{"axis", {0, 0, 1}}, {"offset", {0, 0, 0}}}});
    j[std::to_string(o.id)] = e;
  }
  write_text_file((fs::path(root) / "models" / "models_info.json").string(), j.dump(2) + "\n");
}

void write_ply(const std::string& path, const pose::Mesh& mesh, double scale) {
  const bool colours = mesh.colors.cols() == mesh.vertices.cols() && mesh.colors.cols() > 0;
  std::ostringstream s;
  s << "ply\nformat ascii 1.0\ncomment cullnet, units: metres x " << scale << "\n"
    << "element vertex " << mesh.vertices.cols() << "\n"
    << "property float x\nproperty float y\nproperty float z\n";
  if (colours) s << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  s << "element face " << mesh.triangles.cols() << "\nproperty list uchar int vertex_indices\n"
    << "end_header\n";
  char buf[128];
  for (Eigen::Index v = 0; v < mesh.vertices.cols(); ++v) {
    std::snprintf(buf, sizeof buf, "%.9g %.9g %.9g", mesh.vertices(0, v) * scale,
                  mesh.vertices(1, v) * scale, mesh.vertices(2, v) * scale);
    s << buf;
    if (colours) {
      for (int c = 0; c < 3; ++c) {
        const float x = std::min(1.0f, std::max(0.0f, mesh.colors(c, v)));
        s << ' ' << static_cast<int>(std::lround(x * 255.0f));
      }
    }
    s << '\n';
  }
  for (Eigen::Index t = 0; t < mesh.triangles.cols(); ++t)
    s << "3 " << mesh.triangles(0, t) << ' ' << mesh.triangles(1, t) << ' ' << mesh.triangles(2, t)
      << '\n';
  write_text_file(path, s.str());
}

void write_bop_scene(const std::string& scene_dir, const std::vector<BopFrame>& frames) {
  json cam = json::object(), gt = json::object(), info = json::object();
  for (const BopFrame& f : frames) {
    const std::string key = std::to_string(f.image_id);
    cam[key] = {{"cam_K", {f.K.fx, 0.0, f.K.cx, 0.0, f.K.fy, f.K.cy, 0.0, 0.0, 1.0}},
                {"depth_scale", 1.0}};
    json g = json::array(), in = json::array();
    for (const BopFrame::Gt& o : f.gts) {
      json r = json::array(), t = json::array();
      for (int i = 0; i < 3; ++i)
        for (int k = 0; k < 3; ++k) r.push_back(o.pose.R(i, k));  // row-major
      for (int i = 0; i < 3; ++i) t.push_back(mm(o.pose.t[i]));
      g.push_back({{"cam_R_m2c", r}, {"cam_t_m2c", t}, {"obj_id", o.obj_id}});
      const double fract =
          o.px_count_all > 0 ? static_cast<double>(o.px_count_visib) / o.px_count_all : 0.0;
      in.push_back({{"bbox_obj", bbox(o.bbox_obj)},
                    {"bbox_visib", bbox(o.bbox_visib)},
                    {"px_count_all", o.px_count_all},
                    {"px_count_valid", o.px_count_all},
                    {"px_count_visib", o.px_count_visib},
                    {"visib_fract", fract}});
    }
    gt[key] = g;
    info[key] = in;
  }
  const fs::path d(scene_dir);
  write_text_file((d / "scene_camera.json").string(), cam.dump(2) + "\n");
  write_text_file((d / "scene_gt.json").string(), gt.dump(2) + "\n");
  write_text_file((d / "scene_gt_info.json").string(), info.dump(2) + "\n");
}

}  // namespace cullnet::data
