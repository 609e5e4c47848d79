#include "nn/loss/normaliser.h"

#include <cmath>
#include <sstream>
#include <stdexcept>

namespace cullnet::nn {

Normaliser Normaliser::count(double count) {
  if (!std::isfinite(count) || count <= 0) {
    std::ostringstream s;
    s << "Normaliser::count: the count must be finite and > 0, got " << count;
    throw std::invalid_argument(s.str());
  }
  return Normaliser(false, count);
}

Normaliser Normaliser::sum_of_weights() {
  return Normaliser(true, 0);
}

std::string Normaliser::str() const {
  if (by_sum_of_weights_) return "sum_of_weights";
  std::ostringstream s;
  s << "count(" << count_ << ")";
  return s.str();
}

}  // namespace cullnet::nn
