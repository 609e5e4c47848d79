// load_mesh on fuzzed files, and compute_model_info on what it returns (what every
// reader does next). The first byte picks the extension (.ply, .obj, .off, .stl), the rest
// is the file. PLY goes to our reader (pose/ply_reader.h), the others to assimp and our
// checks on its output (pose/mesh.cpp); either must turn every bad file into a
// std::runtime_error naming it, and a mesh that loads has finite vertices and indices in
// range. Anything else is a bug (in our code, or in assimp: then the input shows what we
// must not pass to it).
#include <cmath>
#include <cstdlib>
#include <stdexcept>

#include "fuzz_util.h"
#include "pose/mesh.h"
#include "pose/model_info.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace cullnet;
  if (size < 1) return 0;
  static const char* kExtensions[] = {".ply", ".obj", ".off", ".stl"};
  const std::string path = fuzz::scratch() + "/mesh" + kExtensions[data[0] % 4];
  fuzz::write_file(path, data + 1, size - 1);
  try {
    // In process: the fuzzer sees our checks of what assimp returns (pose/mesh.h).
    const pose::Mesh m = pose::load_mesh(path, 0.001, pose::MeshLoadOptions{false});
    if (m.vertices.cols() < 1 || m.triangles.cols() < 1 || !m.vertices.allFinite() ||
        m.triangles.minCoeff() < 0 || m.triangles.maxCoeff() >= m.vertices.cols())
      std::abort();
    const pose::ModelInfo info = pose::compute_model_info(m);
    if (!std::isfinite(info.diameter)) std::abort();
  } catch (const std::runtime_error& e) {
    fuzz::expect_named(e, path);
  }
  std::remove(path.c_str());
  return 0;
}
