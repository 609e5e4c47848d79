// Per-object model information: 3D bounding box, diameter and the 9 keypoints (pose/keypoints.h).
// Units are those of the vertices (metres after load_mesh, see pose/mesh.h).
#pragma once

#include <Eigen/Core>

#include "pose/mesh.h"

namespace cullnet::pose {

struct ModelInfo {
  Eigen::Vector3d box_min = Eigen::Vector3d::Zero();  // (xmin, ymin, zmin)
  Eigen::Vector3d box_max = Eigen::Vector3d::Zero();  // (xmax, ymax, zmax)
  double diameter = 0;                                // largest vertex-to-vertex distance
  Eigen::Matrix3Xd keypoints;                         // (3, 9), order of pose/keypoints.h
};

// Box, exact diameter and keypoints of the (3, V) points. Throws std::invalid_argument when
// V == 0 or a coordinate is not finite.
ModelInfo compute_model_info(const Eigen::Matrix3Xd& vertices);
inline ModelInfo compute_model_info(const Mesh& mesh) {
  return compute_model_info(mesh.vertices);
}

// Exact diameter max_{a,b} |X_a - X_b|. Prunes with a proven bound and then compares the
// survivors pairwise: with c the box centre and r = max_b |X_b - c|, a vertex a can only be an
// end of a pair longer than L when |X_a - c| + r > L (triangle inequality); L starts at the
// length of a double-normal pair found by repeated farthest-point search. The result equals
// diameter_reference to rounding. Worst case (every vertex on the bounding sphere) is the
// O(V^2) loop; typical meshes keep a few percent of their vertices.
double diameter(const Eigen::Matrix3Xd& vertices);

// Plain O(V^2) all-pairs diameter; the reference the tests compare `diameter` with.
double diameter_reference(const Eigen::Matrix3Xd& vertices);

}  // namespace cullnet::pose
