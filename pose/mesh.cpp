#include "pose/mesh.h"

#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <Eigen/LU>
#include <assimp/Importer.hpp>
#include <cmath>
#include <fstream>
#include <stdexcept>
#include <vector>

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

// Appends every mesh referenced by `node` and its children, each under its accumulated
// node-to-root transform. A mirroring transform (det < 0) flips the winding back to CCW.
void gather(const aiScene& scene, const aiNode& node, const Eigen::Matrix4d& parent, Gather* g) {
  const Eigen::Matrix4d T = parent * to_eigen(node.mTransformation);
  const Eigen::Matrix3d A = T.topLeftCorner<3, 3>();
  const bool mirrored = A.determinant() < 0;
  for (unsigned m = 0; m < node.mNumMeshes; ++m) {
    const aiMesh& mesh = *scene.mMeshes[node.mMeshes[m]];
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
    for (unsigned f = 0; f < mesh.mNumFaces; ++f) {
      const aiFace& face = mesh.mFaces[f];
      if (face.mNumIndices != 3) continue;  // points and lines left after triangulation
      Eigen::Vector3i tri(base + static_cast<int>(face.mIndices[0]),
                          base + static_cast<int>(face.mIndices[1]),
                          base + static_cast<int>(face.mIndices[2]));
      if (mirrored) std::swap(tri[1], tri[2]);
      g->triangles.push_back(tri);
    }
  }
  for (unsigned c = 0; c < node.mNumChildren; ++c) gather(scene, *node.mChildren[c], T, g);
}

}  // namespace

Mesh load_mesh(const std::string& path, double scale) {
  if (!std::isfinite(scale) || scale <= 0) {
    throw std::invalid_argument("load_mesh(" + path + "): scale must be positive and finite");
  }
  if (!std::ifstream(path).good()) {
    throw std::runtime_error("load_mesh: cannot open '" + path + "'");
  }
  Assimp::Importer importer;
  const aiScene* scene =
      importer.ReadFile(path, aiProcess_Triangulate | aiProcess_JoinIdenticalVertices);
  if (scene == nullptr || scene->mRootNode == nullptr) {
    throw std::runtime_error("load_mesh: cannot read '" + path + "': " + importer.GetErrorString());
  }
  Gather g;
  gather(*scene, *scene->mRootNode, Eigen::Matrix4d::Identity(), &g);
  if (g.vertices.empty() || g.triangles.empty()) {
    throw std::runtime_error("load_mesh: '" + path + "' has no triangles");
  }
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
