// read_linemod on fuzzed label files. The input is cut at NUL bytes (fuzz_util.h): the
// first part is the image list (train.txt), each further part the label of image
// 00000<i> (at most 8); images 0..7 exist (empty files: verify_images is off) and the
// model is a fixed box. A DataError naming a file of the dataset or a dataset whose
// poses are finite; anything else is a bug.
#include <cstdlib>

#include "data/bop_writer.h"
#include "data/linemod.h"
#include "fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  namespace fs = std::filesystem;
  using namespace cullnet;
  static const std::string root = [] {
    const std::string r = fuzz::scratch() + "/linemod";
    fs::create_directories(r + "/ape/JPEGImages");
    fs::create_directories(r + "/ape/labels");
    for (int i = 0; i < 8; ++i)
      fuzz::write_file(r + "/ape/JPEGImages/00000" + std::to_string(i) + ".jpg", "");
    // A 10 x 8 x 6 cm box, the size of LINEMOD's ape.
    pose::Mesh box;
    box.vertices.resize(3, 8);
    for (int i = 0; i < 8; ++i)
      box.vertices.col(i) << (i & 1 ? 0.05 : -0.05), (i & 2 ? 0.04 : -0.04), (i & 4 ? 0.03 : -0.03);
    box.triangles.resize(3, 2);
    box.triangles << 0, 1, 2, 1, 3, 2;
    data::write_ply(r + "/ape/ape.ply", box, 1.0);
    return r;
  }();
  const std::vector<std::string> parts = fuzz::split_at_nul(data, size);
  fuzz::write_file(root + "/ape/train.txt", parts[0]);
  for (size_t i = 0; i < 8; ++i) {
    const std::string label = root + "/ape/labels/00000" + std::to_string(i) + ".txt";
    std::error_code ec;
    fs::remove(label, ec);
    if (i + 1 < parts.size()) fuzz::write_file(label, parts[i + 1]);
  }
  try {
    const data::Dataset ds = data::read_linemod(root, "ape", "train");
    for (const data::Sample& s : ds.samples)
      for (const data::Instance& inst : s.instances)
        if (!inst.pose.t.allFinite() || !inst.pose.R.allFinite() || !inst.keypoints_2d.allFinite())
          std::abort();
  } catch (const data::DataError& e) {
    fuzz::expect_named(e, root);
  }
  return 0;
}
