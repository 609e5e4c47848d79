// A mesh made ready for repeated mask rasterisation (prepare once, run many times):
// triangle indices checked once, vertices at the same position merged into one, and the
// test that decides whether back faces may be skipped (closed()).
//
// closed(): every undirected edge {a, b} of the merged mesh is used as often in the
// direction a -> b as in b -> a, i.e. the triangles form a 2-cycle (their boundary
// chain is zero). A closed surface whose triangles all keep a consistent winding
// passes; a mesh with a hole, a flipped triangle or a dangling face does not. Triangles
// that repeat a merged vertex cover nothing (zero area in every pose) and are dropped.
// Why a closed mesh's silhouette is the union of its front faces: mask_rasterizer.cpp.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "pose/mesh.h"

namespace cullnet::render {

class PreparedMesh {
 public:
  // Throws std::invalid_argument naming the triangle with a vertex index outside
  // [0, V), or the vertex with a non-finite coordinate.
  explicit PreparedMesh(const pose::Mesh& mesh);

  // The mesh as given (the plain rasterisers draw this one).
  const pose::Mesh& source() const { return source_; }

  // (3, V') distinct vertex positions, model frame, metres.
  const Eigen::Matrix3Xd& vertices() const { return vertices_; }
  // (3, T') triangles over vertices(), in source order, without those that repeat a vertex.
  const Eigen::Matrix3Xi& triangles() const { return triangles_; }

  bool closed() const { return unbalanced_edges_ == 0; }
  // Undirected edges whose two directions are not used equally often (0 when closed).
  int64_t unbalanced_edges() const { return unbalanced_edges_; }

  // True when `mesh` has exactly the vertices and triangles this was prepared from
  // (bitwise), so a cached PreparedMesh may stand for it.
  bool prepared_from(const pose::Mesh& mesh) const;

 private:
  pose::Mesh source_;
  Eigen::Matrix3Xd vertices_;
  Eigen::Matrix3Xi triangles_;
  int64_t unbalanced_edges_ = 0;
};

}  // namespace cullnet::render
