// Reader for the LINEMOD layout of the earlier single-shot pose code (Tekin et al. 2018,
// github.com/microsoft/singleshotpose), which the CullNet paper's KPN builds on:
//
//   <root>/<obj>/JPEGImages/000000.jpg
//   <root>/<obj>/labels/000000.txt   21 numbers: class, 9 points (x y) divided by the
//                                    image width / height, x range, y range
//   <root>/<obj>/mask/0000.png       (single-shot pose drops the first "00" of the stem;
//                                    000000.png is accepted too)
//   <root>/<obj>/train.txt, test.txt one image path per line (only the file name is used)
//   <root>/<obj>/<obj>.ply           the model, in METRES
//
// The 9 label points are in single-shot pose's order (pose/keypoints.h): the projection
// of the MODEL ORIGIN, then the 8 box corners in our bit order. There is no pose in the
// labels, so the pose is computed by EPnP (+ Levenberg-Marquardt refinement, pose/epnp.h)
// from the 9 label points against the matching 3D points (origin, corners of the .ply's
// bounding box); a label whose mean reprojection error after PnP exceeds
// `max_reprojection_px` is a bad entry. Instance::keypoints_2d holds the label points
// converted to our order (box centre first).
// The camera is LINEMOD's (fx 572.4114, fy 573.57043, cx 325.2611, cy 242.04899, 640x480).
#pragma once

#include <string>

#include "data/dataset.h"

namespace cullnet::data {

struct LinemodOptions {
  ReadOptions read;
  pose::Intrinsics K{572.4114, 573.57043, 325.2611, 242.04899};
  int width = 640, height = 480;
  // Object id: 0 = from the folder name by the BOP LINEMOD numbering (ape 1 ... phone
  // 15), else this value. Symmetric: BOP's eggbox and glue, unless forced here.
  int obj_id = 0;
  bool force_symmetric = false;
  double max_reprojection_px = 2.0;
};

// Reads one object folder's list ("train" -> train.txt, "test" -> test.txt, or a file
// name inside the folder). A listed image that is missing, or whose label is bad (not 21
// numbers, no pose, reprojection error above the limit), is skipped and reported in
// Dataset::summary; the rotation found by PnP goes through repair_rotation (data/dataset.h).
// Throws DataError naming the file and the problem when the folder, list or model is
// missing, when no listed image is usable, or (without read.skip_bad) when an image fails
// read.verify_images.
Dataset read_linemod(const std::string& root, const std::string& object, const std::string& list,
                     const LinemodOptions& options = {});

// BOP LINEMOD object id of a folder name ("ape" -> 1, ..., "phone" -> 15), or 0.
int linemod_object_id(const std::string& name);

}  // namespace cullnet::data
