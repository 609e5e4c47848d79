// Decoding the KPN's three output grids into keypoint proposals, with exactly the
// parameterisation the loss trains (pipeline/kpn_loss.h):
//   x_0 = sigmoid(o_0), y_0 = sigmoid(o_1); x_k = o_2k, y_k = o_2k+1 (k >= 1);
//   pixel u = (j + x) * S / G, v = (i + y) * S / G (network-input pixels);
//   confidence sigmoid(o_2n); class probabilities softmax over the last c channels.
// top-k: the k cells of highest confidence over all scales (ties: lower scale, row,
// column first), optionally only cells whose most likely class is `class_id`.
#pragma once

#include <Eigen/Core>
#include <array>
#include <vector>

#include "nn/tensor.h"

namespace cullnet::pipeline {

struct KpnProposal {
  Eigen::Matrix2Xd keypoints;  // (2, n) network-input pixels
  double confidence = 0;
  int class_id = 0;  // argmax of the class scores (0 without classes)
  double class_probability = 1;
  int scale = 0, row = 0, col = 0;
};

// The top-k proposals of image `n` of the batch; k <= 0 or k > cells: all cells.
// class_id < 0: any class. Throws ShapeError on outputs that do not fit n keypoints.
std::vector<KpnProposal> decode_top_k(const std::array<const nn::Tensor*, 3>& outputs, int64_t n,
                                      int64_t keypoints, int64_t input_size, int k,
                                      int class_id = -1);

// One cell (no sorting): for tests and for the loss's consistency check.
KpnProposal decode_cell(const nn::Tensor& output, int64_t n, int64_t keypoints, int64_t input_size,
                        int64_t row, int64_t col);

}  // namespace cullnet::pipeline
