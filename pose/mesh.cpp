#include "pose/mesh.h"

#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <Eigen/LU>
#include <assimp/Importer.hpp>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <stdexcept>
#include <vector>

#include "pose/child_process.h"
#include "pose/ply_reader.h"

namespace cullnet::pose {

namespace {

struct Gather {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<Eigen::Vector3f> colors;
  std::vector<Eigen::Vector3i> triangles;
  bool all_colored = true;
};

Eigen::Matrix4d to_eigen(const aiMatrix4x4& m) {
  Eigen::Matrix4d e;
  e << m.a1, m.a2, m.a3, m.a4, m.b1, m.b2, m.b3, m.b4, m.c1, m.c2, m.c3, m.c4, m.d1, m.d2, m.d3,
      m.d4;
  return e;
}

// Node depth beyond which a scene is refused rather than recursed into (a file can nest
// nodes arbitrarily deep; real models have a handful of levels).
constexpr int kMaxNodeDepth = 256;
// Vertex indices are int (Eigen::Matrix3Xi): at most this many vertices in all.
constexpr size_t kMaxVertices = size_t{1} << 30;

// Appends every mesh referenced by `node` and its children, each under its accumulated
// node-to-root transform. A mirroring transform (det < 0) flips the winding back to CCW.
// assimp does not validate what it returns (no aiProcess_ValidateDataStructure), so every
// mesh reference and vertex index is checked here; throws std::runtime_error naming `path`.
void gather(const aiScene& scene, const aiNode& node, const Eigen::Matrix4d& parent, int depth,
            const std::string& path, Gather* g) {
  const auto fail = [&](const std::string& what) {
    return std::runtime_error("load_mesh: '" + path + "': " + what);
  };
  if (depth > kMaxNodeDepth)
    throw fail("nodes nested deeper than " + std::to_string(kMaxNodeDepth) + " levels");
  const Eigen::Matrix4d T = parent * to_eigen(node.mTransformation);
  const Eigen::Matrix3d A = T.topLeftCorner<3, 3>();
  const bool mirrored = A.determinant() < 0;
  for (unsigned m = 0; m < node.mNumMeshes; ++m) {
    const unsigned index = node.mMeshes[m];
    if (index >= scene.mNumMeshes || scene.mMeshes[index] == nullptr)
      throw fail("node refers to mesh " + std::to_string(index) + " of " +
                 std::to_string(scene.mNumMeshes));
    const aiMesh& mesh = *scene.mMeshes[index];
    if (mesh.mNumVertices > 0 && mesh.mVertices == nullptr) throw fail("mesh without vertices");
    if (mesh.mNumVertices > kMaxVertices - g->vertices.size())
      throw fail("more than " + std::to_string(kMaxVertices) + " vertices");
    const int base = static_cast<int>(g->vertices.size());
    const bool colored = mesh.HasVertexColors(0);
    g->all_colored = g->all_colored && colored;
    for (unsigned v = 0; v < mesh.mNumVertices; ++v) {
      const aiVector3D& p = mesh.mVertices[v];
      g->vertices.push_back(A * Eigen::Vector3d(p.x, p.y, p.z) + T.topRightCorner<3, 1>());
      if (colored) {
        const aiColor4D& c = mesh.mColors[0][v];
        g->colors.emplace_back(c.r, c.g, c.b);
      } else {
        g->colors.emplace_back(1.f, 1.f, 1.f);
      }
    }
    if (mesh.mNumFaces > 0 && mesh.mFaces == nullptr) throw fail("mesh without faces");
    for (unsigned f = 0; f < mesh.mNumFaces; ++f) {
      const aiFace& face = mesh.mFaces[f];
      if (face.mNumIndices < 3 || face.mIndices == nullptr) continue;  // points and lines
      for (unsigned k = 0; k < face.mNumIndices; ++k)
        if (face.mIndices[k] >= mesh.mNumVertices)
          throw fail("face " + std::to_string(f) + " refers to vertex " +
                     std::to_string(face.mIndices[k]) + " of a mesh with " +
                     std::to_string(mesh.mNumVertices));
      // Polygons as a fan from their first vertex: what assimp's aiProcess_Triangulate
      // does for the convex polygons of real models, which we do not ask for because its
      // internal assertion aborts the process on some files (fuzz_mesh,
      // tests/fuzz/regressions/mesh/ply_polygons_abort_assimps_triangulation).
      for (unsigned k = 1; k + 1 < face.mNumIndices; ++k) {
        Eigen::Vector3i tri(base + static_cast<int>(face.mIndices[0]),
                            base + static_cast<int>(face.mIndices[k]),
                            base + static_cast<int>(face.mIndices[k + 1]));
        if (mirrored) std::swap(tri[1], tri[2]);
        g->triangles.push_back(tri);
      }
    }
  }
  for (unsigned c = 0; c < node.mNumChildren; ++c)
    if (node.mChildren[c]) gather(scene, *node.mChildren[c], T, depth + 1, path, g);
}

// PLY files go to our reader (pose/ply_reader.h), never to assimp's: assimp 5.2 allocates
// what a face's list count says (5.2 GB for one line), does not return on a header without
// "end_header", and on a ".ply" file that is not PLY probes its other importers, one of
// which corrupts its heap (fuzz_mesh; tests/fuzz/regressions/mesh/, docs/robustness.md).
// A file is PLY by its name or by its first bytes, whatever its name says.
bool is_ply(std::istream& in, const std::string& path) {
  std::string ext = path.size() >= 4 ? path.substr(path.size() - 4) : "";
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  std::string head(3, '\0');
  in.read(head.data(), static_cast<std::streamsize>(head.size()));
  head.resize(static_cast<size_t>(in.gcount()));
  return ext == ".ply" || starts_as_ply(head);
}

// The formats assimp reads for us. With one of these extensions assimp 5.2 uses only
// that importer; with any other (or none) it probes every importer by signature, code the
// fuzzer cannot see into (docs/robustness.md, "Open"), so such names are refused first.
bool assimp_extension(const std::string& path, std::string& ext) {
  const size_t dot = path.find_last_of('.');
  const size_t slash = path.find_last_of("/\\");
  ext = dot == std::string::npos || (slash != std::string::npos && dot < slash) ? ""
                                                                                : path.substr(dot);
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".obj" || ext == ".off" || ext == ".stl" || ext == ".3ds";
}

// assimp's part of load_mesh: the scene's vertices, colours and triangles, with every
// check of gather, and none of them empty.
Gather read_with_assimp(const std::string& path) {
  Assimp::Importer importer;
  // ValidateDataStructure runs first and refuses a scene with faces of no index or
  // indices beyond their mesh: without it assimp's own later steps abort the process on
  // such a file (fuzz_mesh, tests/fuzz/regressions/mesh/off_face_cut_short_aborts_assimp).
  const aiScene* scene =
      importer.ReadFile(path, aiProcess_ValidateDataStructure | aiProcess_JoinIdenticalVertices);
  if (scene == nullptr || scene->mRootNode == nullptr) {
    throw std::runtime_error("load_mesh: cannot read '" + path + "': " + importer.GetErrorString());
  }
  Gather g;
  gather(*scene, *scene->mRootNode, Eigen::Matrix4d::Identity(), 0, path, &g);
  if (g.vertices.empty() || g.triangles.empty()) {
    throw std::runtime_error("load_mesh: '" + path + "' has no triangles");
  }
  return g;
}

// Gather as bytes, from the child to the parent: V, T and all_colored, then the vertices
// (3 V doubles), the colours (3 V floats, only when all_colored) and the triangles (3 T ints).
std::string to_bytes(const Gather& g) {
  const uint64_t header[3] = {g.vertices.size(), g.triangles.size(), g.all_colored ? 1u : 0u};
  std::string out(reinterpret_cast<const char*>(header), sizeof header);
  const auto append = [&](const auto& v) {
    out.append(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(v[0]));
  };
  append(g.vertices);
  if (g.all_colored) append(g.colors);
  append(g.triangles);
  return out;
}

// The inverse of to_bytes; every count is checked against the bytes there are before
// anything is allocated for it.
Gather from_bytes(const std::string& bytes, const std::string& path) {
  const auto fail = [&]() {
    return std::runtime_error("load_mesh: '" + path + "': the parser returned a malformed mesh");
  };
  uint64_t header[3];
  if (bytes.size() < sizeof header) throw fail();
  std::memcpy(header, bytes.data(), sizeof header);
  const uint64_t V = header[0], T = header[1];
  const bool colored = header[2] == 1;
  if (V > kMaxVertices || T > (bytes.size() / (3 * sizeof(int))) || header[2] > 1) throw fail();
  const uint64_t expect = sizeof header + V * sizeof(Eigen::Vector3d) +
                          (colored ? V * sizeof(Eigen::Vector3f) : 0) + T * sizeof(Eigen::Vector3i);
  if (bytes.size() != expect) throw fail();
  Gather g;
  g.all_colored = colored;
  size_t at = sizeof header;
  const auto take = [&](auto& v, uint64_t n) {
    v.resize(n);
    std::memcpy(static_cast<void*>(v.data()), bytes.data() + at, n * sizeof(v[0]));
    at += n * sizeof(v[0]);
  };
  take(g.vertices, V);
  if (colored) take(g.colors, V);
  take(g.triangles, T);
  for (const Eigen::Vector3i& t : g.triangles)
    if (t.minCoeff() < 0 || static_cast<uint64_t>(t.maxCoeff()) >= V) throw fail();
  return g;
}

}  // namespace

Mesh load_mesh(const std::string& path, double scale) {
  return load_mesh(path, scale, MeshLoadOptions{});
}

Mesh load_mesh(const std::string& path, double scale, const MeshLoadOptions& options) {
  if (!std::isfinite(scale) || scale <= 0) {
    throw std::invalid_argument("load_mesh(" + path + "): scale must be positive and finite");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in.good()) {
    throw std::runtime_error("load_mesh: cannot open '" + path + "'");
  }
  if (is_ply(in, path)) return read_ply(path, scale);
  std::string ext;
  if (!assimp_extension(path, ext))
    throw std::runtime_error("load_mesh: '" + path + "': unsupported mesh format" +
                             (ext.empty() ? std::string(" (no extension)") : " '" + ext + "'") +
                             "; expected .ply, .obj, .off, .stl or .3ds");
  const Gather g = options.assimp_in_child
                       ? from_bytes(run_in_child([&]() { return to_bytes(read_with_assimp(path)); },
                                                 "load_mesh: '" + path + "'"),
                                    path)
                       : read_with_assimp(path);
  Mesh mesh;
  const auto V = static_cast<Eigen::Index>(g.vertices.size());
  mesh.vertices.resize(3, V);
  for (Eigen::Index i = 0; i < V; ++i) mesh.vertices.col(i) = scale * g.vertices[i];
  if (!mesh.vertices.allFinite()) {
    throw std::runtime_error("load_mesh: '" + path + "' has non-finite vertex coordinates");
  }
  if (g.all_colored) {
    mesh.colors.resize(3, V);
    for (Eigen::Index i = 0; i < V; ++i) mesh.colors.col(i) = g.colors[i];
  }
  mesh.triangles.resize(3, static_cast<Eigen::Index>(g.triangles.size()));
  for (size_t i = 0; i < g.triangles.size(); ++i) {
    mesh.triangles.col(static_cast<Eigen::Index>(i)) = g.triangles[i];
  }
  return mesh;
}

}  // namespace cullnet::pose
