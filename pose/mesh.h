// Mesh and model info. Units: everything downstream of loading is in METRES
// (the loader takes the file's scale: BOP/LINEMOD-BOP meshes are in millimetres, so 0.001).
#pragma once

#include <Eigen/Core>
#include <string>

namespace cullnet::pose {

struct Mesh {
  Eigen::Matrix3Xd vertices;   // (3, V), model frame, metres
  Eigen::Matrix3Xi triangles;  // (3, T), vertex indices, counter-clockwise seen from outside
  Eigen::Matrix3Xf colors;     // (3, V) RGB in [0, 1], or empty (0 columns) when the file has none
};

struct MeshLoadOptions {
  // OBJ, OFF, STL and 3DS are parsed by assimp in a child process (pose/child_process.h):
  // a crash, hang or heap corruption of assimp on a bad file becomes an error naming the
  // file, and the caller's process is untouched. false: in this process (the fuzz
  // target, which must see our checks of assimp's output).
  bool assimp_in_child = true;
};

// Loads a mesh; vertices multiplied by `scale`, polygons triangulated as fans.
// PLY (a ".ply" name, or a file starting with "ply") is read by our own reader,
// pose/ply_reader.h, which checks every declared size before allocating. OBJ, OFF, STL and
// 3DS (by extension, any case) go through assimp: all sub-meshes merged, node transforms
// applied; any other name is refused before assimp sees it (it would probe every importer).
// Throws std::runtime_error naming the file when it is missing, unreadable or
// empty, when a PLY file breaks a rule of read_ply, and when what assimp returns is
// inconsistent (a face index beyond its mesh's vertices, a node naming a missing mesh,
// nodes nested deeper than 256 levels, non-finite vertices), and when assimp's child
// process crashes, hangs (300 s) or returns nothing.
Mesh load_mesh(const std::string& path, double scale = 1.0);
Mesh load_mesh(const std::string& path, double scale, const MeshLoadOptions& options);

}  // namespace cullnet::pose
