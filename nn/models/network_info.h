// A human-readable description of a network rebuilt from a weights file: what
// `cullnet info FILE` prints.
#pragma once

#include <string>

#include "nn/models/network_file.h"

namespace cullnet::nn::models {

// Architecture and its layers in brief, hyper-parameters (the metadata), parameter
// count, FLOPs (2 x multiply-adds of conv and linear layers) for one input of the
// configured size, and the output shapes.
std::string describe_network(LoadedNetwork& net);

}  // namespace cullnet::nn::models
