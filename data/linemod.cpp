#include "data/linemod.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "pose/epnp.h"
#include "pose/keypoints.h"
#include "pose/mesh.h"
#include "pose/model_info.h"
#include "render/image.h"

namespace cullnet::data {
namespace {

namespace fs = std::filesystem;

// Parses "<class> x0 y0 ... x8 y8 xrange yrange" (21 numbers).
std::vector<double> read_label(const fs::path& path) {
  std::ifstream in(path);
  if (!in) throw DataError(path.string() + ": missing label file");
  std::vector<double> v;
  std::string tok;
  // Stops at the 22nd number: a huge file is refused without being read (or held).
  while (v.size() <= 21 && in >> tok) {
    if (tok.size() > 64) throw DataError(path.string() + ": a token of more than 64 characters");
    try {
      size_t used = 0;
      v.push_back(std::stod(tok, &used));
      if (used != tok.size()) throw std::invalid_argument(tok);
    } catch (const std::exception&) {
      throw DataError(path.string() + ": \"" + tok + "\" is not a number");
    }
  }
  if (v.size() != 21)
    throw DataError(path.string() +
                    ": expected 21 numbers (class, 9 x y points, x range, "
                    "y range), got " +
                    (v.size() > 21 ? std::string("more") : std::to_string(v.size())));
  for (double x : v)
    if (!std::isfinite(x)) throw DataError(path.string() + ": non-finite number");
  return v;
}

// fs::exists without the exception: a name from the image list may be one that no file
// can have (fuzz_linemod: a 300-character line threw "File name too long" out of
// read_linemod); such a file is missing, and reported as missing.
bool file_exists(const fs::path& p) {
  std::error_code ec;
  return fs::exists(p, ec);
}

std::string find_mask(const fs::path& dir, const std::string& stem) {
  const fs::path same = dir / (stem + ".png");
  if (file_exists(same)) return same.string();
  if (stem.size() > 2 && stem.compare(0, 2, "00") == 0) {
    const fs::path short_name = dir / (stem.substr(2) + ".png");
    if (file_exists(short_name)) return short_name.string();
  }
  return "";
}

}  // namespace

int linemod_object_id(const std::string& name) {
  static const char* kNames[] = {"ape",  "benchvise",   "bowl",    "cam",  "can",
                                 "cat",  "cup",         "driller", "duck", "eggbox",
                                 "glue", "holepuncher", "iron",    "lamp", "phone"};
  for (int i = 0; i < 15; ++i)
    if (name == kNames[i]) return i + 1;
  return 0;
}

Dataset read_linemod(const std::string& root, const std::string& object, const std::string& list,
                     const LinemodOptions& opt) {
  const fs::path dir = fs::path(root) / object;
  if (!fs::is_directory(dir)) throw DataError(dir.string() + ": object folder does not exist");
  const fs::path list_path = dir / (list == "train" || list == "test" ? list + ".txt" : list);
  std::ifstream in(list_path);
  if (!in) throw DataError(list_path.string() + ": missing image list");

  // The model: box, diameter, and the 3D points of the label order.
  const fs::path ply = dir / (object + ".ply");
  if (!fs::exists(ply)) throw DataError(ply.string() + ": missing model file");
  const pose::Mesh mesh = pose::load_mesh(ply.string(), 1.0);  // metres
  const pose::ModelInfo mi = pose::compute_model_info(mesh);
  ObjectInfo info;
  info.id = opt.obj_id > 0 ? opt.obj_id : linemod_object_id(object);
  if (info.id <= 0) throw DataError(dir.string() + ": unknown LINEMOD object name; pass an obj_id");
  info.min = mi.box_min;
  info.size = mi.box_max - mi.box_min;
  info.diameter = mi.diameter;
  info.symmetric = opt.force_symmetric || object == "eggbox" || object == "glue";
  info.model_path = ply.string();
  info.model_scale = 1.0;
  const Eigen::Matrix3Xd X = pose::singleshotpose_keypoints(mi.box_min, mi.box_max);

  Dataset ds;
  ds.objects[info.id] = info;
  ds.summary.reader = "read_linemod";
  ReadSummary& sum = ds.summary;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.pop_back();
    if (line.empty()) continue;
    const std::string stem = fs::path(line).stem().string();
    Sample s;
    s.id = object + "/" + stem;
    s.width = opt.width;
    s.height = opt.height;
    s.K = opt.K;
    const fs::path jpg = dir / "JPEGImages" / (stem + ".jpg"),
                   png = dir / "JPEGImages" / (stem + ".png");
    if (file_exists(jpg)) {
      s.image_path = jpg.string();
    } else if (file_exists(png)) {
      s.image_path = png.string();
    } else {
      ++sum.images_skipped;
      sum.skipped.push_back(list_path.string() + " line " + std::to_string(line_no) +
                            ": missing image " + jpg.string() + " (or .png)");
      continue;
    }
    // The image's one instance: a bad label drops the image.
    const fs::path label_path = dir / "labels" / (stem + ".txt");
    try {
      const std::vector<double> v = read_label(label_path);
      Eigen::Matrix2Xd uv(2, pose::kNumKeypoints);  // pixels, single-shot pose order
      for (int k = 0; k < pose::kNumKeypoints; ++k) {
        uv(0, k) = v[1 + 2 * k] * opt.width;
        uv(1, k) = v[2 + 2 * k] * opt.height;
      }
      pose::EPnPOptions pnp;
      pnp.refine = true;
      const pose::PnPResult r = pose::solve_epnp(opt.K, X, uv, pnp);
      if (!r.ok)
        throw DataError(label_path.string() + ": no pose from the label (" + r.reason + ")");
      if (r.reprojection_error > opt.max_reprojection_px) {
        std::ostringstream msg;
        msg << label_path.string() << ": label points do not fit the model's box (mean "
            << "reprojection error " << r.reprojection_error << " px after PnP)";
        throw DataError(msg.str());
      }
      Instance inst;
      inst.obj_id = info.id;
      inst.pose = r.pose;
      inst.pose.R =
          repair_rotation(r.pose.R, opt.read, label_path.string() + " (pose by PnP)", sum);
      inst.mask_path = find_mask(dir / "mask", stem);
      try {
        inst.keypoints_2d = pose::from_singleshotpose_2d(uv);
      } catch (const std::invalid_argument& e) {
        throw DataError(label_path.string() + ": " + e.what());
      }
      s.instances.push_back(std::move(inst));
    } catch (const DataError& e) {
      ++sum.instances_skipped;
      ++sum.images_skipped;
      sum.skipped.push_back(e.what());
      continue;
    }
    if (opt.read.verify_images) {
      try {
        const render::Image im = render::load_image(s.image_path);
        if (im.width != s.width || im.height != s.height)
          throw DataError(s.image_path + ": image is " + std::to_string(im.width) + "x" +
                          std::to_string(im.height) + ", expected " + std::to_string(s.width) +
                          "x" + std::to_string(s.height));
      } catch (const std::runtime_error& e) {
        if (!opt.read.skip_bad) throw;
        ++sum.images_skipped;
        sum.skipped.push_back(e.what());
        continue;
      }
    }
    ds.samples.push_back(std::move(s));
  }
  if (ds.samples.empty()) {
    if (sum.skipped.empty()) throw DataError(list_path.string() + ": lists no images");
    if (!opt.read.skip_bad)
      throw DataError(list_path.string() + ": no usable image (" +
                      std::to_string(sum.skipped.size()) +
                      " entries skipped; the first: " + sum.skipped.front() + ")");
  }
  return ds;
}

}  // namespace cullnet::data
