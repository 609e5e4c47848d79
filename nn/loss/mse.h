// Weighted (masked) mean squared error.
//
//   L = (1/Z) * sum_i w_i * (pred_i - target_i)^2,    dL/dpred_i = 2 w_i (pred_i - target_i) / Z
//
// The keypoint proposal network's coordinate and confidence terms are this loss with a
// per-element weight (1 on responsible cells, 0 or a no-object scale elsewhere) normalised
// by the number of responsible cells, Normaliser::count(n). With no weight and
// Normaliser::sum_of_weights() it is PyTorch's MSELoss (mean over elements).
#pragma once

#include "nn/loss/normaliser.h"
#include "nn/tensor.h"

namespace cullnet::nn {

// pred, target: any shape, equal; weight: same shape, entries finite and >= 0, or nullptr
// (all ones). dpred is resized to pred's shape and overwritten. Returns L.
// Throws ShapeError / std::invalid_argument naming the bad argument.
double mse_loss(const Tensor& pred, const Tensor& target, const Tensor* weight, const Normaliser& z,
                Tensor& dpred);

}  // namespace cullnet::nn
