#include "render/prepared_mesh.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <stdexcept>
#include <string>

namespace cullnet::render {

namespace {

// Merged index of each vertex: vertices with equal coordinates (== on doubles, so -0 and
// +0 too, which project to the same pixel) share the index of the first of them; indices
// follow the order of first occurrence.
std::vector<int> merge_equal_vertices(const Eigen::Matrix3Xd& v, Eigen::Matrix3Xd& merged) {
  const int V = static_cast<int>(v.cols());
  std::vector<int> order(static_cast<size_t>(V));
  std::iota(order.begin(), order.end(), 0);
  auto less = [&](int a, int b) {
    for (int k = 0; k < 3; ++k)
      if (v(k, a) != v(k, b)) return v(k, a) < v(k, b);
    return a < b;
  };
  std::sort(order.begin(), order.end(), less);
  std::vector<int> first(static_cast<size_t>(V));  // first vertex at the same position
  for (int i = 0; i < V; ++i) {
    const int a = order[i];
    first[a] = (i > 0 && v.col(order[i - 1]) == v.col(a)) ? first[order[i - 1]] : a;
  }
  std::vector<int> id(static_cast<size_t>(V));
  int n = 0;
  for (int a = 0; a < V; ++a) id[a] = first[a] == a ? n++ : id[first[a]];
  merged.resize(3, n);
  for (int a = 0; a < V; ++a)
    if (first[a] == a) merged.col(id[a]) = v.col(a);
  return id;
}

// Undirected edges whose directions are not used equally often.
int64_t count_unbalanced_edges(const Eigen::Matrix3Xi& tri) {
  struct Use {
    uint64_t key;  // (min << 32) | max
    int sign;      // +1 when used as min -> max
  };
  std::vector<Use> uses;
  uses.reserve(3 * static_cast<size_t>(tri.cols()));
  for (Eigen::Index t = 0; t < tri.cols(); ++t)
    for (int k = 0; k < 3; ++k) {
      const uint32_t a = static_cast<uint32_t>(tri(k, t)),
                     b = static_cast<uint32_t>(tri((k + 1) % 3, t));
      const uint64_t lo = std::min(a, b), hi = std::max(a, b);
      uses.push_back({(lo << 32) | hi, a < b ? 1 : -1});
    }
  std::sort(uses.begin(), uses.end(), [](const Use& x, const Use& y) { return x.key < y.key; });
  int64_t unbalanced = 0;
  for (size_t i = 0; i < uses.size();) {
    size_t j = i;
    int sum = 0;
    for (; j < uses.size() && uses[j].key == uses[i].key; ++j) sum += uses[j].sign;
    unbalanced += sum != 0;
    i = j;
  }
  return unbalanced;
}

}  // namespace

PreparedMesh::PreparedMesh(const pose::Mesh& mesh) {
  const Eigen::Index V = mesh.vertices.cols(), T = mesh.triangles.cols();
  for (Eigen::Index i = 0; i < V; ++i)
    if (!mesh.vertices.col(i).allFinite())
      throw std::invalid_argument("PreparedMesh: vertex " + std::to_string(i) +
                                  " has a non-finite coordinate");
  for (Eigen::Index t = 0; t < T; ++t)
    for (int k = 0; k < 3; ++k)
      if (mesh.triangles(k, t) < 0 || mesh.triangles(k, t) >= V)
        throw std::invalid_argument("PreparedMesh: triangle " + std::to_string(t) +
                                    " has vertex index " + std::to_string(mesh.triangles(k, t)) +
                                    " outside [0, " + std::to_string(V) + ")");
  source_.vertices = mesh.vertices;
  source_.triangles = mesh.triangles;

  const std::vector<int> id = merge_equal_vertices(mesh.vertices, vertices_);
  triangles_.resize(3, T);
  Eigen::Index n = 0;
  for (Eigen::Index t = 0; t < T; ++t) {
    const int a = id[mesh.triangles(0, t)], b = id[mesh.triangles(1, t)],
              c = id[mesh.triangles(2, t)];
    if (a == b || b == c || c == a) continue;
    triangles_.col(n++) << a, b, c;
  }
  triangles_.conservativeResize(3, n);
  unbalanced_edges_ = count_unbalanced_edges(triangles_);
}

bool PreparedMesh::prepared_from(const pose::Mesh& mesh) const {
  auto same = [](const auto& a, const auto& b) {
    return a.rows() == b.rows() && a.cols() == b.cols() &&
           (a.size() == 0 || std::memcmp(a.data(), b.data(),
                                         sizeof(*a.data()) * static_cast<size_t>(a.size())) == 0);
  };
  return same(mesh.vertices, source_.vertices) && same(mesh.triangles, source_.triangles);
}

}  // namespace cullnet::render
