// The dataset types every reader produces and the loader consumes: one Sample per
// image, with every annotated object instance in it. Units: metres, pixels; poses map
// model to camera (pose/camera.h); image pixel (0, 0) is the centre of the top-left pixel.
#pragma once

#include <Eigen/Core>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "pose/camera.h"

namespace cullnet::data {

// Every error about a dataset's files: the message names the file and what is wrong.
class DataError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// One object model of a dataset (BOP models_info.json, converted to metres).
struct ObjectInfo {
  int id = 0;
  double diameter = 0;                             // metres
  Eigen::Vector3d min = Eigen::Vector3d::Zero();   // 3D bounding box corner, metres
  Eigen::Vector3d size = Eigen::Vector3d::Zero();  // bounding box extent, metres
  bool symmetric = false;                          // has discrete or continuous symmetries
  std::string model_path;  // the mesh file (empty when the dataset has none)
  double model_scale = 1;  // factor load_mesh needs to get metres (BOP: 0.001)
};

// One annotated object instance in an image.
struct Instance {
  int obj_id = 0;
  pose::Pose pose;              // model -> camera, metres
  std::string mask_path;        // full silhouette (BOP mask/), may be empty
  std::string mask_visib_path;  // visible part (BOP mask_visib/), may be empty
  double visib_fract = 1;       // from scene_gt_info.json when present
  // (2, 9) annotated keypoints in pixels, our order, when the dataset stores them
  // (LINEMOD labels); empty otherwise (the loader projects them from the pose).
  Eigen::Matrix2Xd keypoints_2d;
};

struct Sample {
  std::string image_path;
  int width = 0, height = 0;  // expected image size; load_sample checks it
  pose::Intrinsics K;
  std::vector<Instance> instances;
  std::string id;  // "<split>/<scene>/<image>" or "<obj>/<stem>", for messages
};

struct Dataset {
  std::map<int, ObjectInfo> objects;
  std::vector<Sample> samples;
  // Entries skipped because they were bad (only with ReadOptions::skip_bad), one
  // message each naming the file and the problem.
  std::vector<std::string> skipped;
};

struct ReadOptions {
  // Skip bad entries (and count them in Dataset::skipped) instead of throwing.
  bool skip_bad = false;
  // Load every image (and mask) while reading to check that it exists, decodes and has
  // the size the dataset declares. Slow; off by default (load_sample checks again).
  bool verify_images = false;
  // A pose is a rotation when |R^T R - I|_max <= tol and |det R - 1| <= tol.
  double rotation_tol = 1e-3;
};

// Throws DataError "<where>: ..." unless R is a rotation within `tol` (see ReadOptions).
void check_rotation(const Eigen::Matrix3d& R, double tol, const std::string& where);

// The 9 model-frame keypoints of the paper from an object's 3D bounding box:
// (3, 9), column 0 = box centre, column 1 + j = corner j (pose/keypoints.h order).
Eigen::Matrix3Xd bbox_keypoints(const ObjectInfo& info);

}  // namespace cullnet::data
