#include "nn/models/darknet_weights.h"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <vector>

#include "nn/io/tensor_file.h"

namespace cullnet::nn::models {

namespace {

// The first `limit` bytes of the file (all of it when shorter), and its full size in
// `file_size`: a file larger than the network it loads into is never held in memory.
std::vector<char> read_prefix(const std::string& path, uint64_t limit, uint64_t* file_size) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) throw FormatError(path + ": cannot open Darknet weights file");
  const std::streamoff end = in.tellg();
  if (end < 0) throw FormatError(path + ": cannot tell the file's size");
  *file_size = static_cast<uint64_t>(end);
  std::vector<char> bytes(std::min(*file_size, limit));
  in.seekg(0);
  if (!in.read(bytes.data(), static_cast<std::streamsize>(bytes.size())))
    throw FormatError(path + ": read error");
  return bytes;
}

template <class T>
T read_scalar(const std::vector<char>& bytes, size_t offset) {
  T v;
  std::memcpy(&v, bytes.data() + offset, sizeof v);
  return v;
}

}  // namespace

DarknetLoadResult load_darknet_weights(const std::string& path, KeypointProposalNet& net,
                                       int max_convs) {
  // Every byte the network can take: the largest header and every conv layer.
  const auto convs = net.convs();
  uint64_t network_bytes = 20;
  for (const auto& [index, cv] : convs) {
    int64_t n = cv->conv().weight.value.numel();
    n += cv->bn() ? 4 * cv->bn()->weight.value.numel() : cv->conv().bias.value.numel();
    network_bytes += static_cast<uint64_t>(n) * sizeof(float);
  }
  uint64_t file_size = 0;
  const std::vector<char> bytes = read_prefix(path, network_bytes, &file_size);
  if (max_convs < 0 && file_size > network_bytes)
    throw FormatError(path + ": " + std::to_string(file_size) + " bytes, more than the " +
                      std::to_string(network_bytes) + " that the network's " +
                      std::to_string(convs.size()) + " conv layers and a header can hold");
  DarknetLoadResult r;
  if (bytes.size() < 12)
    throw FormatError(path + ": " + std::to_string(bytes.size()) +
                      " bytes, shorter than a Darknet header");
  r.header.major = read_scalar<int32_t>(bytes, 0);
  r.header.minor = read_scalar<int32_t>(bytes, 4);
  r.header.revision = read_scalar<int32_t>(bytes, 8);
  if (r.header.major < 0 || r.header.minor < 0 || r.header.major > 1000 || r.header.minor > 1000)
    throw FormatError(path + ": Darknet version " + std::to_string(r.header.major) + "." +
                      std::to_string(r.header.minor) +
                      " is not supported (transposed or not a .weights file)");
  const size_t header_bytes = static_cast<size_t>(r.header.bytes());
  if (bytes.size() < header_bytes)
    throw FormatError(path + ": " + std::to_string(bytes.size()) + " bytes, header of version " +
                      std::to_string(r.header.major) + "." + std::to_string(r.header.minor) +
                      " needs " + std::to_string(header_bytes));
  r.header.seen = header_bytes == 20 ? read_scalar<int64_t>(bytes, 12)
                                     : static_cast<int64_t>(read_scalar<int32_t>(bytes, 12));

  if (max_convs > static_cast<int>(convs.size()))
    throw FormatError(path + ": " + std::to_string(max_convs) + " conv layers requested, the " +
                      "network has " + std::to_string(convs.size()));
  size_t offset = header_bytes;

  for (const auto& [index, cv] : convs) {
    if (max_convs >= 0 && r.convs_loaded == max_convs) break;
    if (max_convs < 0 && offset == bytes.size()) break;  // every whole layer read
    // Destination tensors in file order.
    std::vector<Tensor*> parts;
    if (BatchNorm2d* bn = cv->bn())
      parts = {&bn->bias.value, &bn->weight.value, &bn->running_mean, &bn->running_var};
    else
      parts = {&cv->conv().bias.value};
    parts.push_back(&cv->conv().weight.value);
    int64_t need = 0;
    for (const Tensor* t : parts) need += t->numel() * static_cast<int64_t>(sizeof(float));
    const int64_t left = static_cast<int64_t>(bytes.size() - offset);
    if (need > left)
      throw FormatError(path + ": truncated in cfg layer " + std::to_string(index) + " (conv " +
                        std::to_string(r.convs_loaded) + "): needs " + std::to_string(need) +
                        " bytes, " + std::to_string(left) + " left");
    for (Tensor* t : parts) {
      std::memcpy(t->data(), bytes.data() + offset, t->numel() * sizeof(float));
      offset += t->numel() * sizeof(float);
    }
    cv->weights_changed();  // cached transforms and folded BatchNorm are stale now
    r.last_layer = index;
    ++r.convs_loaded;
  }
  if (max_convs < 0 && offset != bytes.size())
    throw FormatError(path + ": " + std::to_string(bytes.size() - offset) +
                      " bytes left after all " + std::to_string(r.convs_loaded) +
                      " conv layers of the network");
  r.trailing_bytes = static_cast<int64_t>(file_size - offset);
  return r;
}

}  // namespace cullnet::nn::models
