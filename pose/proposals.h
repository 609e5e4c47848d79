// KPN OUTPUT CONTRACT (the networks, the training losses and the pipeline follow this).
//
// For one image, each output scale s is a float array of shape (C, H_s, W_s), W fastest
// (element (c, i, j) at data[(c * H + i) * W + j]), with C = 2n + 1 + c_cls:
//   channel 2k, 2k+1   x, y offset t_x, t_y of keypoint k (k = 0..n-1, order of pose/keypoints.h)
//                      from the cell's top-left corner, in grid units;
//   channel 2n         confidence logit;
//   channels 2n+1..    class logits (c_cls of them; c_cls may be 0).
// Decoding of the cell in row i, column j (image_width x image_height is the network input):
//   keypoint 0 (centre): x = (sigmoid(t_x) + j) / W * image_width,  y = (sigmoid(t_y) + i) / H *
//   image_height keypoints 1..n-1:    x = (t_x + j) / W * image_width,           y = (t_y + i) / H
//   * image_height confidence = sigmoid(logit), class scores = softmax(class logits).
//   With KpnLayout::sigmoid_centre false (a network trained with neighbour cells,
//   pipeline/kpn_loss.h) the centre is decoded like the others, without the sigmoid.
// The grid maps [0, W) onto [0, image_width): targets and decoding use the same map, so pixel
// coordinates are those of the camera model (pose/camera.h) with no added offset.
// Proposals are ranked by confidence over all scales; the top k (6 by default) are kept,
// optionally k per class (class = argmax of the class scores).
//
// Training targets for one object at every scale: the responsible cell is the one containing
// the projected centre keypoint; its offset targets invert the decoding (the centre target is the
// sigmoid's value, in [0, 1)); the confidence target of EVERY cell is the mean of eq. 1
// (pose/confidence.h) between the keypoints that cell predicts (decoded) and the ground truth.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "pose/confidence.h"

namespace cullnet::pose {

struct KpnLayout {
  int num_keypoints = 9;       // n
  int num_classes = 1;         // c_cls
  bool sigmoid_centre = true;  // keypoint 0's offset through a sigmoid (KpnConfig)
  int channels() const { return 2 * num_keypoints + 1 + num_classes; }
};

// One output scale of one image: a view of (C, H, W) floats, W fastest.
struct ScaleOutput {
  const float* data = nullptr;
  int H = 0, W = 0;
};

struct Proposal {
  Eigen::Matrix2Xd keypoints;  // (2, n) pixels of the network input image
  double confidence = 0;       // sigmoid of channel 2n
  int class_id = 0;            // argmax of the class scores (0 when c_cls = 0)
  double class_score = 1;      // its softmax probability (1 when c_cls = 0)
  int scale = 0;               // index into the ScaleOutput list
  int cell_i = 0, cell_j = 0;  // row, column of the cell
};

struct DecodeOptions {
  int image_width = 0, image_height = 0;  // network input size in pixels
  int top_k = 6;                          // proposals kept (per class when per_class)
  bool per_class = false;
};

// (2, n) decoded keypoints of cell (i, j) of one scale.
Eigen::Matrix2Xd decode_cell(const ScaleOutput& scale, const KpnLayout& layout, int i, int j,
                             int image_width, int image_height);

// Every cell of every scale, decoded (the plain reference path).
std::vector<Proposal> decode_all_proposals(const std::vector<ScaleOutput>& scales,
                                           const KpnLayout& layout, const DecodeOptions& options);

// Sorts by confidence (ties: lower scale, then lower cell index first) and keeps the top k
// (per class when per_class: k per class, all classes, ordered by confidence).
std::vector<Proposal> select_top_k(std::vector<Proposal> proposals, const DecodeOptions& options);

// Same result as select_top_k(decode_all_proposals(...)), but ranks the confidence channel first
// and decodes only the kept cells.
std::vector<Proposal> top_k_proposals(const std::vector<ScaleOutput>& scales,
                                      const KpnLayout& layout, const DecodeOptions& options);

// Ground-truth targets of one object at one scale.
struct ScaleTargets {
  int H = 0, W = 0;
  bool has_cell = false;         // false when the centre projects outside the image
  int cell_i = -1, cell_j = -1;  // responsible cell
  std::vector<float> mask;       // (H, W), 1 at the responsible cell, 0 elsewhere
  Eigen::Matrix2Xd offsets;      // (2, n) target offsets of the responsible cell: centre in [0, 1)
                                 // (the target of sigmoid(t)), others the raw t
  int class_id = 0;
};

// `keypoints` (2, n) are the object's ground-truth pixels in the network input image.
// Throws std::invalid_argument on a size mismatch, non-positive sizes or non-finite keypoints.
ScaleTargets make_scale_targets(const Eigen::Matrix2Xd& keypoints, int class_id, int H, int W,
                                int image_width, int image_height);

// Confidence target of one cell: eq. 1 averaged over the keypoints it predicts.
inline double confidence_target(const Eigen::Matrix2Xd& predicted, const Eigen::Matrix2Xd& truth,
                                const ConfidenceParams& params = {}) {
  return keypoint_confidence(predicted, truth, params);
}

// (H, W) confidence targets of every cell of one scale from the network's current output.
std::vector<float> confidence_targets(const ScaleOutput& scale, const KpnLayout& layout,
                                      const Eigen::Matrix2Xd& truth, int image_width,
                                      int image_height, const ConfidenceParams& params = {});

}  // namespace cullnet::pose
