// Binary cross-entropy on sigmoid outputs, computed from the logits so that it stays
// finite for saturated outputs (PyTorch's BCEWithLogitsLoss):
//
//   s_i = sigmoid(z_i),  l_i = -t_i log s_i - (1 - t_i) log(1 - s_i)
//                            = max(z_i, 0) - z_i t_i + log(1 + exp(-|z_i|))
//   L = (1/Z) * sum_i w_i l_i,    dL/dz_i = w_i (s_i - t_i) / Z
//
// Targets may be soft (any value in [0, 1]).
#pragma once

#include "nn/loss/normaliser.h"
#include "nn/tensor.h"

namespace cullnet::nn {

// logits, target: any shape, equal; targets in [0, 1]; weight as in mse_loss. dlogits is
// resized to logits' shape and overwritten. Returns L.
double sigmoid_bce_loss(const Tensor& logits, const Tensor& target, const Tensor* weight,
                        const Normaliser& z, Tensor& dlogits);

}  // namespace cullnet::nn
