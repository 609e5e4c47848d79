// The n = 9 keypoints of an object: the centre and the 8 corners of its 3D bounding box.
//
// ORDER (used by the KPN outputs, the training targets, EPnP and every label file we write):
//   keypoint 0     = centre of the 3D bounding box, ((xmin+xmax)/2, (ymin+ymax)/2, (zmin+zmax)/2)
//   keypoint j + 1 = corner j, j = 0..7, with
//                    corner j = (j & 4 ? xmax : xmin, j & 2 ? ymax : ymin, j & 1 ? zmax : zmin).
// Note that keypoint 0 is the BOX centre, not the model origin.
//
// Earlier single-shot-pose label files (Tekin et al., singleshotpose `get_3D_corners`) store
// 9 points whose first point is the projection of the MODEL ORIGIN (0, 0, 0) followed by the 8
// corners in the same min/max bit order as ours (x slowest, z fastest). Only point 0 differs;
// from_singleshotpose_2d converts such 2D labels without needing the pose (see below).
#pragma once

#include <Eigen/Core>

namespace cullnet::pose {

inline constexpr int kNumKeypoints = 9;

// (3, 9) keypoints in our order from the box corners `lo` = (xmin, ymin, zmin), `hi` = (xmax, ...).
Eigen::Matrix3Xd bounding_box_keypoints(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi);

// (3, 9) 3D points of the single-shot-pose order: model origin, then the 8 corners.
Eigen::Matrix3Xd singleshotpose_keypoints(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi);

// Converts 9 image points in single-shot-pose order (origin projection first, corners next,
// (2, 9) pixels) into our order. The corners are copied; the projection of the box centre is
// the common point of the four projected space diagonals (corner j -- corner 7 - j), since a
// pinhole projection maps lines to lines and keeps incidence. It is computed as the least-
// squares intersection of those four lines. Throws std::invalid_argument on a wrong shape,
// non-finite values, or diagonals that do not define a point (degenerate projection).
Eigen::Matrix2Xd from_singleshotpose_2d(const Eigen::Matrix2Xd& ssp);

}  // namespace cullnet::pose
