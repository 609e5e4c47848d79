// Procedural meshes (metres) for tests, benchmarks and synthetic scenes. Triangles are
// counter-clockwise seen from outside (pose/mesh.h); no vertex colours.
#pragma once

#include <Eigen/Core>

#include "pose/mesh.h"

namespace cullnet::render {

// The axis-aligned box [lo, hi]: 8 vertices, 12 triangles.
pose::Mesh make_box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi);

// A rectangle in the plane z = 0 spanning [-hx, hx] x [-hy, hy], its front facing -z
// (towards a camera at the origin looking along +z when translated to z > 0), cut into
// nx x ny cells of two triangles each.
pose::Mesh make_grid_quad(double hx, double hy, int nx = 1, int ny = 1);

// An icosahedron subdivided `subdivisions` times (20 * 4^s triangles: s = 5 gives 20480)
// with its vertices pushed onto the sphere of the given radius.
pose::Mesh make_icosphere(double radius, int subdivisions);

}  // namespace cullnet::render
