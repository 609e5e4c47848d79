// Sigmoid + squared error on logits: CullNet's confidence loss. CullNet (Gupta et al.
// 2019) trains its sigmoid output with an L2 loss against the target confidence of each
// pose proposal, a number in [0, 1] computed from the keypoint errors.
//
//   s_i = sigmoid(z_i),  L = (1/Z) * sum_i w_i * (s_i - t_i)^2,
//   dL/dz_i = 2 w_i (s_i - t_i) s_i (1 - s_i) / Z
//
// Taking logits (CullNetResNet::logits()) gives the gradient w.r.t. the logit directly.
// Equivalent to mse_loss on sigmoid(z) followed by the sigmoid's backward.
#pragma once

#include "nn/loss/normaliser.h"
#include "nn/tensor.h"

namespace cullnet::nn {

// logits, target: any shape, equal; targets in [0, 1]; weight as in mse_loss. dlogits is
// resized to logits' shape and overwritten. Returns L.
double sigmoid_mse_loss(const Tensor& logits, const Tensor& target, const Tensor* weight,
                        const Normaliser& z, Tensor& dlogits);

}  // namespace cullnet::nn
