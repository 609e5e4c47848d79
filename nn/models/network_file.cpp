#include "nn/models/network_file.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>

#include "nn/io/tensor_file.h"

namespace cullnet::nn::models {

std::string format_double(double v) {
  char buf[64];
  for (int precision = 1; precision <= 17; ++precision) {
    std::snprintf(buf, sizeof buf, "%.*g", precision, v);
    if (std::strtod(buf, nullptr) == v) break;
  }
  return buf;
}

namespace {

const std::string& require_key(const Metadata& m, const std::string& key,
                               const std::string& source) {
  auto it = m.find(key);
  if (it == m.end()) throw FormatError(source + ": metadata key '" + key + "' is missing");
  return it->second;
}

int64_t parse_int(const Metadata& m, const std::string& key, const std::string& source) {
  const std::string& v = require_key(m, key, source);
  char* end = nullptr;
  const long long x = std::strtoll(v.c_str(), &end, 10);
  if (v.empty() || *end != '\0')
    throw FormatError(source + ": metadata key '" + key + "' = '" + v + "' is not an integer");
  return x;
}

double parse_double(const Metadata& m, const std::string& key, const std::string& source) {
  const std::string& v = require_key(m, key, source);
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end != '\0')
    throw FormatError(source + ": metadata key '" + key + "' = '" + v + "' is not a number");
  return x;
}

void require_arch(const Metadata& m, const std::string& arch, const std::string& source) {
  const std::string& a = require_key(m, "arch", source);
  if (a != arch) throw FormatError(source + ": arch '" + a + "' where '" + arch + "' was expected");
}

template <class Config>
Config validated(Config c, const std::string& source) {
  try {
    c.validate();
  } catch (const std::invalid_argument& e) {
    throw FormatError(source + ": " + e.what());
  }
  return c;
}

// Limits on what a file's metadata may ask for, checked before the network is built
// (weights_format.md, "Limits on network metadata"). Hard caps keep the head and the
// activations of a forward bounded; the width is checked against the file's own size.
constexpr double kMaxWidth = 4.0;
constexpr int64_t kMaxInputSize = 4096;
constexpr int64_t kMaxKeypoints = 1024, kMaxClasses = 1024, kMaxInChannels = 64;

void require_at_most(const std::string& source, const std::string& key, double value,
                     double limit) {
  // Whole numbers as integers ("5000", not format_double's shortest "5e+03").
  const auto text = [](double v) {
    return v == std::floor(v) && std::abs(v) < 1e18 ? std::to_string(static_cast<int64_t>(v))
                                                    : format_double(v);
  };
  if (value > limit)
    throw FormatError(source + ": metadata '" + key + "' = " + text(value) + " exceeds the limit " +
                      text(limit));
}

// Parameters scale with width^2, so the network a file rebuilds needs about
// width^2 * params_at_width_1 floats; refuse a file holding fewer than half of them before
// that memory is allocated (max(1, round(c * width)) channels make tiny widths larger, and
// the slack of 2^20 covers them). A file must hold every tensor, so this refuses only
// files that apply_weights would refuse later.
void require_plausible_size(const TensorFile& file, const std::string& source, double width,
                            double params_at_width_1) {
  const std::string optim = kOptimiserStatePrefix;
  uint64_t floats = 0;
  for (const auto& [name, t] : file.tensors)
    if (name.compare(0, optim.size(), optim) != 0) floats += static_cast<uint64_t>(t.numel());
  const double needed = width * width * params_at_width_1;
  if (needed / 2 > static_cast<double>(floats) + double(1 << 20))
    throw FormatError(source + ": metadata 'width' = " + format_double(width) + " needs about " +
                      std::to_string(static_cast<uint64_t>(needed)) +
                      " parameters, the file holds " + std::to_string(floats) + " floats");
}

Metadata merged(Metadata base, const Metadata& extra) {
  for (const auto& [k, v] : extra) {
    if (base.count(k))
      throw std::invalid_argument("save_network: metadata key '" + k +
                                  "' is set by the network itself");
    base[k] = v;
  }
  return base;
}

}  // namespace

Metadata kpn_metadata(const KpnConfig& c) {
  Metadata m = {{"arch", kKpnArch},
                {"width", format_double(c.width)},
                {"input_size", std::to_string(c.input_size)},
                {"keypoints", std::to_string(c.keypoints)},
                {"classes", std::to_string(c.classes)}};
  // Written only for the non-default form, so that a paper-form network's file is the
  // same as before the key existed.
  if (!c.sigmoid_centre) m["centre_offset"] = "linear";
  return m;
}

Metadata cullnet_metadata(const CullNetConfig& c) {
  return {{"arch", kCullNetArch},
          {"width", format_double(c.width)},
          {"input_size", std::to_string(c.input_size)},
          {"in_channels", std::to_string(c.in_channels)},
          {"channels_per_group", std::to_string(c.channels_per_group)}};
}

KpnConfig kpn_config_from_metadata(const Metadata& m, const std::string& source) {
  require_arch(m, kKpnArch, source);
  KpnConfig c;
  c.width = parse_double(m, "width", source);
  c.input_size = parse_int(m, "input_size", source);
  c.keypoints = parse_int(m, "keypoints", source);
  c.classes = parse_int(m, "classes", source);
  if (auto it = m.find("centre_offset"); it != m.end()) {
    if (it->second != "linear" && it->second != "sigmoid")
      throw FormatError(source + ": metadata 'centre_offset' = '" + it->second +
                        "', expected 'sigmoid' or 'linear'");
    c.sigmoid_centre = it->second == "sigmoid";
  }
  require_at_most(source, "width", c.width, kMaxWidth);
  require_at_most(source, "input_size", double(c.input_size), double(kMaxInputSize));
  require_at_most(source, "keypoints", double(c.keypoints), double(kMaxKeypoints));
  require_at_most(source, "classes", double(c.classes), double(kMaxClasses));
  return validated(c, source);
}

CullNetConfig cullnet_config_from_metadata(const Metadata& m, const std::string& source) {
  require_arch(m, kCullNetArch, source);
  CullNetConfig c;
  c.width = parse_double(m, "width", source);
  c.input_size = parse_int(m, "input_size", source);
  c.in_channels = parse_int(m, "in_channels", source);
  c.channels_per_group = parse_int(m, "channels_per_group", source);
  require_at_most(source, "width", c.width, kMaxWidth);
  require_at_most(source, "input_size", double(c.input_size), double(kMaxInputSize));
  require_at_most(source, "in_channels", double(c.in_channels), double(kMaxInChannels));
  return validated(c, source);
}

double patch_padding_from_metadata(const Metadata& m, const std::string& source) {
  if (!m.count(kPatchPaddingKey)) return 0.0;
  const double padding = parse_double(m, kPatchPaddingKey, source);
  if (!(padding >= 0 && padding <= 1))
    throw FormatError(source + ": metadata '" + kPatchPaddingKey + "' = " + format_double(padding) +
                      ", expected a fraction in [0, 1]");
  return padding;
}

void LoadedNetwork::set_training(bool training) {
  if (kpn) kpn->set_training(training);
  if (cullnet) cullnet->set_training(training);
}

std::vector<NamedTensor> LoadedNetwork::collect() {
  return kpn ? kpn->collect() : cullnet->collect();
}

Shape LoadedNetwork::input_shape(int64_t batch) const {
  if (kpn) {
    const int64_t s = kpn->config().input_size;
    return Shape{batch, 3, s, s};
  }
  const CullNetConfig& c = cullnet->config();
  return Shape{batch, c.in_channels, c.input_size, c.input_size};
}

std::vector<std::pair<std::string, const Tensor*>> LoadedNetwork::forward(
    const Tensor& x, const std::string& source) {
  if (x.rank() != 4)
    throw ShapeError(source + ": input of rank 4 (N, C, H, W) expected, got " + x.shape().str());
  require_shape(x, input_shape(x.n()), source + ": input for " + arch());
  if (kpn) {
    const auto out = kpn->forward(x);
    return {{"output.s32", out[0]}, {"output.s16", out[1]}, {"output.s8", out[2]}};
  }
  const Tensor& score = cullnet->forward(x);
  return {{"score", &score}, {"logit", &cullnet->logits()}};
}

LoadedNetwork load_network(const std::string& path) {
  LoadedNetwork net;
  const TensorFile file = load_tensor_file(path);
  net.metadata = file.metadata;
  if (!net.metadata.count("arch"))
    throw FormatError(path + ": not a network weights file (no 'arch' metadata key)");
  const std::string& arch = net.metadata.at("arch");
  if (arch == kKpnArch) {
    const KpnConfig c = kpn_config_from_metadata(net.metadata, path);
    require_plausible_size(file, path, c.width, kKpnParamsAtWidth1);
    net.kpn = std::make_unique<KeypointProposalNet>(c);
  } else if (arch == kCullNetArch) {
    const CullNetConfig c = cullnet_config_from_metadata(net.metadata, path);
    require_plausible_size(file, path, c.width, kCullNetParamsAtWidth1);
    net.cullnet = std::make_unique<CullNetResNet>(c);
  } else {
    throw FormatError(path + ": unknown arch '" + arch + "' (expected '" + kKpnArch + "' or '" +
                      kCullNetArch + "')");
  }
  apply_weights(file, path, net.collect());
  net.set_training(false);
  return net;
}

namespace {

// "layers.<i>.<rest>" -> i
int layer_index(const std::string& name) {
  const size_t dot = name.find('.', 7);
  return std::stoi(name.substr(7, dot - 7));
}

// The file's tensor for the backbone tensor `t`: FormatError naming the file when it is
// missing or has another shape (another width).
const Tensor& backbone_tensor(const TensorFile& file, const std::string& path,
                              const NamedTensor& t) {
  const Tensor* src = file.find(t.name);
  if (!src)
    throw FormatError(path + ": backbone tensor '" + t.name + "' " + t.value->shape().str() +
                      " is missing");
  if (src->shape() != t.value->shape())
    throw FormatError(path + ": tensor '" + t.name + "' has shape " + src->shape().str() +
                      ", the network expects " + t.value->shape().str());
  return *src;
}

void require_init_arch(const TensorFile& file, const std::string& path, const std::string& arch) {
  const auto it = file.metadata.find("arch");
  if (it == file.metadata.end())
    throw FormatError(path + ": not a network weights file (no 'arch' metadata key)");
  if (it->second != arch)
    throw FormatError(path + ": arch '" + it->second + "', expected '" + arch +
                      "' to start this network from");
}

}  // namespace

int load_kpn_backbone(const std::string& path, KeypointProposalNet& net) {
  const TensorFile file = load_tensor_file(path);
  std::vector<std::pair<const NamedTensor*, const Tensor*>> copies;
  const std::vector<NamedTensor> tensors = net.collect();
  for (const NamedTensor& t : tensors) {
    if (layer_index(t.name) <= 74) copies.emplace_back(&t, &backbone_tensor(file, path, t));
  }
  for (const auto& [dst, src] : copies) *dst->value = *src;
  for (auto& [i, cv] : net.convs())
    if (i <= 74) cv->weights_changed();
  return static_cast<int>(copies.size());
}

KpnInitReport load_kpn_init(const std::string& path, KeypointProposalNet& net) {
  const TensorFile file = load_tensor_file(path);
  require_init_arch(file, path, kKpnArch);
  // The output convs' rows 0..2n (keypoints, confidence) mean the same in both networks
  // when n does; the class rows after them name other objects.
  const int64_t n = net.config().keypoints;
  const bool same_keypoints =
      file.metadata.count("keypoints") && file.metadata.at("keypoints") == std::to_string(n);
  KpnInitReport report;
  std::vector<std::pair<const NamedTensor*, const Tensor*>> copies, row_copies;
  const std::vector<NamedTensor> tensors = net.collect();
  for (const NamedTensor& t : tensors) {
    const int layer = layer_index(t.name);
    if (layer <= 74) {
      copies.emplace_back(&t, &backbone_tensor(file, path, t));
      continue;
    }
    const Tensor* src = file.find(t.name);
    if (src && src->shape() == t.value->shape()) {
      copies.emplace_back(&t, src);
      continue;
    }
    const bool output = std::find(KeypointProposalNet::kOutputLayers.begin(),
                                  KeypointProposalNet::kOutputLayers.end(),
                                  layer) != KeypointProposalNet::kOutputLayers.end();
    bool rows_fit = output && same_keypoints && src && src->rank() == t.value->rank() &&
                    src->dim(0) >= 2 * n + 1 && t.value->dim(0) >= 2 * n + 1;
    for (int d = 1; rows_fit && d < src->rank(); ++d) rows_fit = src->dim(d) == t.value->dim(d);
    if (rows_fit)
      row_copies.emplace_back(&t, src);
    else
      report.kept.push_back(t.name);
  }
  for (const auto& [dst, src] : copies) *dst->value = *src;
  for (const auto& [dst, src] : row_copies) {
    const int64_t row = src->numel() / src->dim(0);
    std::copy_n(src->data(), (2 * n + 1) * row, dst->value->data());
    report.rows.push_back(dst->name);
  }
  for (auto& [i, cv] : net.convs()) cv->weights_changed();
  report.copied = static_cast<int>(copies.size());
  return report;
}

int load_cullnet_init(const std::string& path, CullNetResNet& net) {
  const TensorFile file = load_tensor_file(path);
  require_init_arch(file, path, kCullNetArch);
  const std::vector<NamedTensor> tensors = net.collect();
  apply_weights(file, path, tensors);
  return static_cast<int>(tensors.size());
}

void save_network(const std::string& path, KeypointProposalNet& net, const Metadata& extra) {
  save_weights(path, merged(net.metadata(), extra), net.collect());
}

void save_network(const std::string& path, CullNetResNet& net, const Metadata& extra) {
  save_weights(path, merged(net.metadata(), extra), net.collect());
}

}  // namespace cullnet::nn::models
