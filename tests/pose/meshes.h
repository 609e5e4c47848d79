// Generated meshes for the pose tests: an axis-aligned box and a UV sphere.
#pragma once

#include <cmath>

#include "pose/mesh.h"

namespace cullnet::pose::testing {

// Box [-hx, hx] x [-hy, hy] x [-hz, hz]: 8 vertices (corner order of pose/keypoints.h), 12
// triangles.
inline Mesh box_mesh(double hx, double hy, double hz) {
  Mesh m;
  m.vertices.resize(3, 8);
  for (int j = 0; j < 8; ++j)
    m.vertices.col(j) << (j & 4 ? hx : -hx), (j & 2 ? hy : -hy), (j & 1 ? hz : -hz);
  m.triangles.resize(3, 12);
  m.triangles << 0, 0, 4, 4, 0, 0, 2, 2, 0, 0, 1, 1,  //
      1, 3, 6, 7, 4, 5, 3, 7, 2, 6, 5, 7,             //
      3, 2, 7, 5, 5, 1, 7, 6, 6, 4, 7, 3;
  return m;
}

// UV sphere of radius r about `c` with `stacks` x `slices` quads (poles included).
inline Mesh sphere_mesh(double r, int stacks, int slices) {
  Mesh m;
  const int V = (stacks + 1) * slices;
  m.vertices.resize(3, V);
  for (int s = 0; s <= stacks; ++s) {
    const double th = M_PI * s / stacks;
    for (int k = 0; k < slices; ++k) {
      const double ph = 2 * M_PI * k / slices;
      m.vertices.col(s * slices + k) << r * std::sin(th) * std::cos(ph),
          r * std::sin(th) * std::sin(ph), r * std::cos(th);
    }
  }
  m.triangles.resize(3, 2 * stacks * slices);
  int t = 0;
  for (int s = 0; s < stacks; ++s) {
    for (int k = 0; k < slices; ++k) {
      const int a = s * slices + k, b = s * slices + (k + 1) % slices;
      const int c = a + slices, d = b + slices;
      m.triangles.col(t++) << a, c, b;
      m.triangles.col(t++) << b, c, d;
    }
  }
  return m;
}

}  // namespace cullnet::pose::testing
