// Normaliser: the Z of a summed loss L = (1/Z) * sum_i w_i * l_i.
//
// The keypoint proposal losses divide by "the number of responsible cells" (a count the
// caller knows), CullNet's confidence loss by the batch size; a masked mean divides by the
// sum of the mask. Both are explicit here so no loss silently picks one.
#pragma once

#include <string>

namespace cullnet::nn {

class Normaliser {
 public:
  // Z = count; count must be finite and > 0 (std::invalid_argument otherwise).
  static Normaliser count(double count);
  // Z = sum_i w_i (the number of elements when there is no weight tensor). A zero sum
  // (nothing selected) gives L = 0 and a zero gradient.
  static Normaliser sum_of_weights();

  bool by_sum_of_weights() const { return by_sum_of_weights_; }
  // Z for a given sum of weights; 0 means "nothing selected" (sum_of_weights only).
  double resolve(double sum_of_weights) const {
    return by_sum_of_weights_ ? sum_of_weights : count_;
  }
  std::string str() const;  // "count(12)" or "sum_of_weights"

 private:
  Normaliser(bool by_sum, double count) : by_sum_of_weights_(by_sum), count_(count) {}
  bool by_sum_of_weights_;
  double count_;
};

}  // namespace cullnet::nn
