// read_bop on fuzzed JSON files. The input is five parts cut at NUL bytes
// (fuzz_util.h): models/models_info.json, camera.json, and scene 000000's
// scene_camera.json, scene_gt.json, scene_gt_info.json; an empty part leaves that file
// out. Images 0..3 exist (empty files: verify_images is off, as by default), so image
// entries reach the instance checks. Then read again with skip_bad. A DataError naming a
// file of the dataset or a dataset; anything else is a bug.
#include <cstdlib>

#include "data/bop.h"
#include "fuzz_util.h"

namespace {

namespace fs = std::filesystem;

void read(const std::string& root, bool skip_bad) {
  using namespace cullnet;
  data::ReadOptions o;
  o.skip_bad = skip_bad;
  try {
    const data::Dataset ds = data::read_bop(root, "train", o);
    for (const data::Sample& s : ds.samples)
      for (const data::Instance& inst : s.instances)
        if (!ds.objects.count(inst.obj_id) || !inst.pose.t.allFinite()) std::abort();
  } catch (const data::DataError& e) {
    cullnet::fuzz::expect_named(e, root);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using cullnet::fuzz::write_file;
  static const std::string root = [] {
    const std::string r = cullnet::fuzz::scratch() + "/bop";
    fs::create_directories(r + "/models");
    fs::create_directories(r + "/train/000000/rgb");
    for (int i = 0; i < 4; ++i)
      write_file(r + "/train/000000/rgb/00000" + std::to_string(i) + ".png", "");
    return r;
  }();
  const std::vector<std::string> parts = cullnet::fuzz::split_at_nul(data, size);
  const std::string files[] = {"/models/models_info.json", "/camera.json",
                               "/train/000000/scene_camera.json", "/train/000000/scene_gt.json",
                               "/train/000000/scene_gt_info.json"};
  for (size_t i = 0; i < 5; ++i) {
    std::error_code ec;
    fs::remove(root + files[i], ec);
    if (i < parts.size() && !parts[i].empty()) write_file(root + files[i], parts[i]);
  }
  read(root, false);
  read(root, true);
  return 0;
}
