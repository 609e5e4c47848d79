#include "nn/models/init.h"

#include <cmath>
#include <stdexcept>

namespace cullnet::nn::models {

void kaiming_normal(Tensor& w, Fan fan, double slope, std::mt19937_64& rng) {
  if (w.rank() < 2)
    throw ShapeError("kaiming_normal: weight of rank >= 2 expected, got " + w.shape().str());
  // fan_in = Cin * kH * kW, fan_out = Cout * kH * kW (PyTorch's convention).
  const int64_t receptive = w.numel() / (w.dim(0) * w.dim(1));
  const int64_t f = (fan == Fan::In ? w.dim(1) : w.dim(0)) * receptive;
  const double gain = std::sqrt(2.0 / (1.0 + slope * slope));
  std::normal_distribution<double> normal(0.0, gain / std::sqrt(static_cast<double>(f)));
  for (int64_t i = 0; i < w.numel(); ++i) w[i] = static_cast<float>(normal(rng));
}

void uniform(Tensor& t, double bound, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-bound, bound);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = static_cast<float>(u(rng));
}

}  // namespace cullnet::nn::models
