// The project's tensor container (".cnt"): weights, checkpoints (weights + optimiser
// state) and plain tensors for debugging all use it. weights_format.md is the contract:
// byte layout, limits, checksum and naming rules are defined there, not here.
#pragma once

#include <cstdint>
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

// The version this code writes and the only one it reads.
constexpr uint32_t kTensorFileVersion = 1;

// Names starting with this prefix hold optimiser state (e.g. "optim/sgd/momentum/<param>").
// Weight loaders skip them; the optimiser that wrote them reads them.
inline constexpr const char* kOptimiserStatePrefix = "optim/";

// Tensor names and metadata keys: 1..255 bytes of [A-Za-z0-9_.:/-].
bool is_valid_tensor_name(const std::string& name);

struct TensorFile {
  // Architecture name, hyper-parameters, anything else, as named strings,
  // e.g. {"arch", "kpn-darknet53"}, {"width", "0.25"}.
  std::map<std::string, std::string> metadata;
  // In file order; names unique.
  std::vector<std::pair<std::string, Tensor>> tensors;

  const Tensor* find(const std::string& name) const;  // nullptr when absent
};

// Atomic: writes "<path>.tmp-<pid>" in the same folder, flushes, fsyncs, renames (and
// fsyncs the folder). On any failure the temporary file is removed, a file already under
// `path` is left untouched, and std::system_error (I/O) or std::invalid_argument (a name,
// key, value or rank the format cannot hold, duplicate names) is thrown naming `path`.
void save_tensor_file(const std::string& path, const TensorFile& file);
// Removes what a save_tensor_file(path, ...) killed mid-write left behind: every
// "<path>.tmp-<pid>" beside `path` whose process is gone (kill(pid, 0) says no such
// process) or is this one (call it when this process is not saving `path`). A temporary
// of another live process is left alone: that process may be writing it. Returns the
// removed files with a line for each ("<file> (left by process <pid>, not running)").
// Files of other base names and names that only look alike (".tmp-12x") are not touched.
std::vector<std::string> remove_stale_temporaries(const std::string& path);
// Checks magic, version, bounds, shapes and checksums; throws FormatError.
TensorFile load_tensor_file(const std::string& path);

// Appends a copy of every NamedTensor (parameters and buffers) under its name.
void add_weights(TensorFile& file, const std::vector<NamedTensor>& tensors);
// Copies the file's tensors into `tensors`, all or nothing: throws FormatError naming
// `source` and the first missing tensor, unexpected tensor (names under
// kOptimiserStatePrefix are skipped), or wrong shape (name, expected, found) before
// anything is written.
void apply_weights(const TensorFile& file, const std::string& source,
                   const std::vector<NamedTensor>& tensors);

// Model weights: every NamedTensor (parameters and buffers) under its name.
void save_weights(const std::string& path, const std::map<std::string, std::string>& metadata,
                  const std::vector<NamedTensor>& tensors);
// Loads into `tensors`; throws FormatError naming the first missing or unexpected
// tensor, or a wrong shape with its name, expected and found shapes. Returns metadata.
std::map<std::string, std::string> load_weights(const std::string& path,
                                                const std::vector<NamedTensor>& tensors);

}  // namespace cullnet::nn
