// Internal helpers of the losses: argument checks shared by several of them.
#pragma once

#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>

#include "nn/tensor.h"

namespace cullnet::nn::detail {

// Weights must have the shape `expected` and be finite and >= 0; `what` names the loss.
inline double checked_weight_sum(const Tensor* weight, const Shape& expected, int64_t count,
                                 const std::string& what) {
  if (!weight) return static_cast<double>(count);
  require_shape(*weight, expected, what + " weight");
  double sum = 0;
  for (int64_t i = 0; i < weight->numel(); ++i) {
    const float w = (*weight)[i];
    if (!(w >= 0) || !std::isfinite(w))
      throw std::invalid_argument(what + ": weight[" + std::to_string(i) + "] = " +
                                  std::to_string(w) + " (weights must be finite and >= 0)");
    sum += w;
  }
  return sum;
}

// Throws unless every target is in [0, 1] (the sigmoid losses' targets).
inline void check_unit_targets(const Tensor& target, const std::string& what) {
  for (int64_t i = 0; i < target.numel(); ++i)
    if (!(target[i] >= 0 && target[i] <= 1))
      throw std::invalid_argument(what + ": target[" + std::to_string(i) +
                                  "] = " + std::to_string(target[i]) + " is outside [0, 1]");
}

}  // namespace cullnet::nn::detail
