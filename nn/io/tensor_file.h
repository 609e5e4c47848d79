// The project's tensor container (".cnt"): weights, checkpoints (weights + optimiser
// state) and plain tensors for debugging all use it. weights_format.md is the contract.
#pragma once

#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "nn/layer.h"
#include "nn/tensor.h"

namespace cullnet::nn {

// Every load problem: message names the file and what is wrong.
class FormatError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct TensorFile {
  // Architecture name, hyper-parameters, anything else, as named strings,
  // e.g. {"arch", "kpn-darknet53"}, {"width", "0.25"}.
  std::map<std::string, std::string> metadata;
  // In file order; names unique.
  std::vector<std::pair<std::string, Tensor>> tensors;

  const Tensor* find(const std::string& name) const;
};

// Atomic: writes "<path>.tmp-<pid>" in the same folder, flushes, fsyncs, renames.
void save_tensor_file(const std::string& path, const TensorFile& file);
// Checks magic, version, bounds, shapes and checksum; throws FormatError.
TensorFile load_tensor_file(const std::string& path);

// Model weights: every NamedTensor (parameters and buffers) under its name.
void save_weights(const std::string& path, const std::map<std::string, std::string>& metadata,
                  const std::vector<NamedTensor>& tensors);
// Loads into `tensors`; throws FormatError naming the first missing or unexpected
// tensor, or a wrong shape with its name, expected and found shapes. Returns metadata.
std::map<std::string, std::string> load_weights(const std::string& path,
                                                const std::vector<NamedTensor>& tensors);

}  // namespace cullnet::nn
