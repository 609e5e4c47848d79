// Seeded parameter initialisation shared by the two networks.
//
// He et al. 2015 ("Delving deep into rectifiers"), Eq. 10: for a layer followed by a
// rectifier with negative slope a, weights ~ N(0, std^2) with
//   std = gain / sqrt(fan),  gain = sqrt(2 / (1 + a^2)),
// where fan is fan_in (forward variance kept) or fan_out (backward variance kept).
// Weight shapes are (Cout, Cin, kH, kW) or (F_out, F_in): fan_in = Cin kH kW,
// fan_out = Cout kH kW.
#pragma once

#include <cstdint>
#include <random>

#include "nn/tensor.h"

namespace cullnet::nn::models {

enum class Fan { In, Out };

// Fills w with N(0, (gain(slope) / sqrt(fan))^2). slope = 0 for ReLU.
void kaiming_normal(Tensor& w, Fan fan, double slope, std::mt19937_64& rng);

// Fills t with U(-bound, bound) (PyTorch's default Linear init uses
// bound = 1 / sqrt(fan_in) for both weight and bias).
void uniform(Tensor& t, double bound, std::mt19937_64& rng);

}  // namespace cullnet::nn::models
