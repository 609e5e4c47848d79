#include "data/bop.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "render/image.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

json read_json(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw DataError(path.string() + ": missing or unreadable file");
  try {
    return json::parse(in);
  } catch (const json::exception& e) {
    throw DataError(path.string() + ": not valid JSON (" + e.what() + ")");
  }
}

const json& member(const json& obj, const std::string& key, const std::string& where) {
  if (!obj.is_object()) throw DataError(where + ": expected a JSON object");
  auto it = obj.find(key);
  if (it == obj.end()) throw DataError(where + ": missing key \"" + key + "\"");
  return *it;
}

double number(const json& obj, const std::string& key, const std::string& where) {
  const json& v = member(obj, key, where);
  if (!v.is_number()) throw DataError(where + ": \"" + key + "\" is not a number");
  return v.get<double>();
}

template <int N>
Eigen::Matrix<double, N, 1> numbers(const json& obj, const std::string& key,
                                    const std::string& where) {
  const json& v = member(obj, key, where);
  if (!v.is_array() || v.size() != N)
    throw DataError(where + ": \"" + key + "\" is not an array of " + std::to_string(N) +
                    " numbers");
  Eigen::Matrix<double, N, 1> out;
  for (int i = 0; i < N; ++i) {
    if (!v[i].is_number()) throw DataError(where + ": \"" + key + "\" has a non-number");
    out[i] = v[i].get<double>();
  }
  return out;
}

// Keys of a BOP per-image map ("0", "1", ...) as sorted integers.
std::vector<int> image_ids(const json& j, const std::string& where) {
  if (!j.is_object()) throw DataError(where + ": expected an object keyed by image id");
  std::vector<int> ids;
  for (auto it = j.begin(); it != j.end(); ++it) {
    try {
      size_t used = 0;
      ids.push_back(std::stoi(it.key(), &used));
      if (used != it.key().size()) throw std::invalid_argument(it.key());
    } catch (const std::exception&) {
      throw DataError(where + ": key \"" + it.key() + "\" is not an image id");
    }
  }
  std::sort(ids.begin(), ids.end());
  return ids;
}

std::string id6(int id) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "%06d", id);
  return buf;
}

struct CameraJson {
  bool present = false;
  pose::Intrinsics K;
  int width = 0, height = 0;
};

CameraJson read_camera(const fs::path& root) {
  CameraJson cam;
  const fs::path path = root / "camera.json";
  if (!fs::exists(path)) return cam;
  const json j = read_json(path);
  const std::string w = path.string();
  cam.present = true;
  cam.K = {number(j, "fx", w), number(j, "fy", w), number(j, "cx", w), number(j, "cy", w)};
  cam.width = static_cast<int>(number(j, "width", w));
  cam.height = static_cast<int>(number(j, "height", w));
  if (cam.width <= 0 || cam.height <= 0) throw DataError(w + ": image size must be positive");
  return cam;
}

void verify_image(const std::string& path, int width, int height, bool grayscale) {
  const render::Image im = render::load_image(path, grayscale);  // throws naming the file
  if (width > 0 && (im.width != width || im.height != height))
    throw DataError(path + ": image is " + std::to_string(im.width) + "x" +
                    std::to_string(im.height) + ", expected " + std::to_string(width) + "x" +
                    std::to_string(height));
}

// One scene folder -> samples appended to `out`.
void read_scene(const fs::path& dir, const std::string& split, const CameraJson& cam,
                const std::map<int, ObjectInfo>& objects, const ReadOptions& opt, Dataset& out) {
  const std::string scene = dir.filename().string();
  const fs::path cam_path = dir / "scene_camera.json", gt_path = dir / "scene_gt.json",
                 info_path = dir / "scene_gt_info.json";
  const json jcam = read_json(cam_path);
  const json jgt = read_json(gt_path);
  json jinfo;
  if (fs::exists(info_path)) jinfo = read_json(info_path);
  const bool has_mask = fs::is_directory(dir / "mask");
  const bool has_visib = fs::is_directory(dir / "mask_visib");

  for (int id : image_ids(jgt, gt_path.string())) {
    const std::string key = std::to_string(id);
    try {
      Sample s;
      s.id = split + "/" + scene + "/" + id6(id);
      s.width = cam.width;
      s.height = cam.height;
      const std::string wcam = cam_path.string() + " image " + key;
      auto cit = jcam.find(key);
      if (cit == jcam.end()) throw DataError(wcam + ": no entry");
      const Eigen::Matrix<double, 9, 1> k = numbers<9>(*cit, "cam_K", wcam);
      s.K = {k[0], k[4], k[2], k[5]};
      if (!(s.K.fx > 0 && s.K.fy > 0))
        throw DataError(wcam + ": cam_K has a non-positive focal length");

      const fs::path rgb = dir / "rgb" / (id6(id) + ".png");
      const fs::path jpg = dir / "rgb" / (id6(id) + ".jpg");
      if (fs::exists(rgb))
        s.image_path = rgb.string();
      else if (fs::exists(jpg))
        s.image_path = jpg.string();
      else
        throw DataError(rgb.string() + ": missing image (no .png or .jpg)");

      const json& gts = jgt[key];
      const std::string wgt = gt_path.string() + " image " + key;
      if (!gts.is_array()) throw DataError(wgt + ": expected an array of instances");
      const json* infos = nullptr;
      if (!jinfo.is_null()) {
        auto iit = jinfo.find(key);
        if (iit != jinfo.end() && iit->is_array() && iit->size() == gts.size()) infos = &*iit;
      }
      for (size_t g = 0; g < gts.size(); ++g) {
        const std::string wi = wgt + " instance " + std::to_string(g);
        Instance inst;
        inst.obj_id = static_cast<int>(number(gts[g], "obj_id", wi));
        if (!objects.count(inst.obj_id))
          throw DataError(wi + ": obj_id " + std::to_string(inst.obj_id) +
                          " is not in models_info.json");
        const Eigen::Matrix<double, 9, 1> r = numbers<9>(gts[g], "cam_R_m2c", wi);
        inst.pose.R = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(r.data());
        check_rotation(inst.pose.R, opt.rotation_tol, wi + " cam_R_m2c");
        inst.pose.t = numbers<3>(gts[g], "cam_t_m2c", wi) * 1e-3;  // mm -> m
        const std::string mname = id6(id) + "_" + id6(static_cast<int>(g)) + ".png";
        if (has_mask && fs::exists(dir / "mask" / mname))
          inst.mask_path = (dir / "mask" / mname).string();
        if (has_visib && fs::exists(dir / "mask_visib" / mname))
          inst.mask_visib_path = (dir / "mask_visib" / mname).string();
        if (infos) {
          auto v = (*infos)[g].find("visib_fract");
          if (v != (*infos)[g].end() && v->is_number()) inst.visib_fract = v->get<double>();
        }
        s.instances.push_back(std::move(inst));
      }
      if (opt.verify_images) {
        verify_image(s.image_path, s.width, s.height, false);
        for (const Instance& inst : s.instances) {
          if (!inst.mask_path.empty()) verify_image(inst.mask_path, s.width, s.height, true);
          if (!inst.mask_visib_path.empty())
            verify_image(inst.mask_visib_path, s.width, s.height, true);
        }
      }
      out.samples.push_back(std::move(s));
    } catch (const std::runtime_error& e) {
      if (!opt.skip_bad) throw;
      out.skipped.push_back(e.what());
    }
  }
}

}  // namespace

std::string bop_model_path(const std::string& root, int obj_id) {
  return (fs::path(root) / "models" / ("obj_" + id6(obj_id) + ".ply")).string();
}

std::map<int, ObjectInfo> read_bop_models(const std::string& root) {
  const fs::path path = fs::path(root) / "models" / "models_info.json";
  const json j = read_json(path);
  if (!j.is_object()) throw DataError(path.string() + ": expected an object keyed by obj_id");
  std::map<int, ObjectInfo> objects;
  for (int id : image_ids(j, path.string())) {
    const json& o = j[std::to_string(id)];
    const std::string w = path.string() + " object " + std::to_string(id);
    ObjectInfo info;
    info.id = id;
    info.diameter = number(o, "diameter", w) * 1e-3;
    info.min =
        Eigen::Vector3d(number(o, "min_x", w), number(o, "min_y", w), number(o, "min_z", w)) * 1e-3;
    info.size =
        Eigen::Vector3d(number(o, "size_x", w), number(o, "size_y", w), number(o, "size_z", w)) *
        1e-3;
    if (!(info.diameter > 0)) throw DataError(w + ": diameter must be positive");
    auto nonempty = [&](const char* key) {
      auto it = o.find(key);
      return it != o.end() && it->is_array() && !it->empty();
    };
    info.symmetric = nonempty("symmetries_discrete") || nonempty("symmetries_continuous");
    const std::string mesh = bop_model_path(root, id);
    if (fs::exists(mesh)) info.model_path = mesh;
    info.model_scale = 1e-3;
    objects[id] = info;
  }
  return objects;
}

Dataset read_bop(const std::string& root, const std::string& split, const ReadOptions& options) {
  const fs::path split_dir = fs::path(root) / split;
  if (!fs::is_directory(split_dir))
    throw DataError(split_dir.string() + ": split folder does not exist");
  Dataset ds;
  ds.objects = read_bop_models(root);
  const CameraJson cam = read_camera(root);

  std::vector<std::pair<int, fs::path>> scenes;
  for (const auto& e : fs::directory_iterator(split_dir)) {
    if (!e.is_directory()) continue;
    const std::string name = e.path().filename().string();
    if (name.empty() || !std::all_of(name.begin(), name.end(),
                                     [](unsigned char c) { return std::isdigit(c) != 0; }))
      continue;
    scenes.emplace_back(std::stoi(name), e.path());
  }
  std::sort(scenes.begin(), scenes.end());
  if (scenes.empty()) throw DataError(split_dir.string() + ": no scene folders");
  for (const auto& [num, dir] : scenes) {
    try {
      read_scene(dir, split, cam, ds.objects, options, ds);
    } catch (const std::runtime_error& e) {
      if (!options.skip_bad) throw;
      ds.skipped.push_back(e.what());
    }
  }
  return ds;
}

}  // namespace cullnet::data
