// Weights files that rebuild their own network: the metadata keys of the two networks,
// and loading/saving a network together with them (container: nn/io/tensor_file.h,
// contract: weights_format.md, section "Network tensor names").
//
// Keys (all values are decimal strings):
//   arch                "kpn-darknet53" or "cullnet-resnet50-gn"
//   width               channel multiplier (shortest decimal that reads back exactly)
//   input_size          S of the (N, C, S, S) input
//   KPN:     keypoints, classes
//   CullNet: in_channels, channels_per_group
// Other keys (a trainer's epoch, a converter's source file, ...) are kept and ignored.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "nn/models/cullnet_resnet.h"
#include "nn/models/kpn.h"

namespace cullnet::nn::models {

inline const std::string kKpnArch = "kpn-darknet53";
inline const std::string kCullNetArch = "cullnet-resnet50-gn";

using Metadata = std::map<std::string, std::string>;

// Parameters and buffers (floats) of each network at width 1 with its default config:
// load_network's size check before building a network from a file's metadata
// (network_file_test checks them against the built networks).
constexpr double kKpnParamsAtWidth1 = 61579932;
constexpr double kCullNetParamsAtWidth1 = 23513217;

Metadata kpn_metadata(const KpnConfig& config);
Metadata cullnet_metadata(const CullNetConfig& config);
// `source` names the file in error messages. Throw nn::FormatError for a missing key,
// another arch, or a value that is not a valid number / fails the config's validate().
KpnConfig kpn_config_from_metadata(const Metadata& m, const std::string& source);
CullNetConfig cullnet_config_from_metadata(const Metadata& m, const std::string& source);

// The crop padding a CullNet was trained with (metadata `patch_padding`, written by
// train-cull; weights_format.md): 0 when absent (the paper's tight crop). Throws
// nn::FormatError, naming the file and the value, for a value outside [0, 1].
constexpr const char* kPatchPaddingKey = "patch_padding";
double patch_padding_from_metadata(const Metadata& m, const std::string& source);

// One of the two networks, rebuilt from a weights file.
struct LoadedNetwork {
  Metadata metadata;
  std::unique_ptr<KeypointProposalNet> kpn;  // exactly one of the two is set
  std::unique_ptr<CullNetResNet> cullnet;

  const std::string& arch() const { return metadata.at("arch"); }
  void set_training(bool training);
  std::vector<NamedTensor> collect();
  // (batch, C, S, S) with C and S from the metadata.
  Shape input_shape(int64_t batch) const;
  // Checks x: (N, C, S, S) against input_shape (ShapeError naming `source`, expected and
  // found shapes), runs the network and returns its outputs under their names:
  //   KPN:     "output.s32", "output.s16", "output.s8" (N, 2n+1+c, S/32 .. S/8)
  //   CullNet: "score" (N, 1), "logit" (N, 1)
  // The tensors are owned by the network.
  std::vector<std::pair<std::string, const Tensor*>> forward(const Tensor& x,
                                                             const std::string& source);
};

// Reads the metadata, builds the network it names and loads every tensor (names and
// shapes checked by apply_weights). Throws nn::FormatError naming the file, also before
// anything is built when the metadata exceed a limit (weights_format.md, "Limits on
// network metadata": the value and the limit are named). The network is in inference mode.
LoadedNetwork load_network(const std::string& path);

// save_weights(path, net.metadata() + extra, net.collect()); extra may not override
// the architecture keys (std::invalid_argument).
void save_network(const std::string& path, KeypointProposalNet& net, const Metadata& extra = {});
void save_network(const std::string& path, CullNetResNet& net, const Metadata& extra = {});

// Copies every backbone tensor (names "layers.<i>." with cfg index i <= 74, i.e. the 52
// convs of darknet53.conv.74) from the weights file at `path` into `net`, leaving the
// head as it is: how a converted Darknet backbone starts a KPN with other keypoints,
// classes or input size. Throws nn::FormatError naming the file and a missing tensor or
// a wrong shape (name, expected, found) before anything is written. Returns the number
// of tensors copied.
int load_kpn_backbone(const std::string& path, KeypointProposalNet& net);

// What load_kpn_init copied: the number of whole tensors; the output convs of which only
// the keypoint and confidence rows were copied (the class count differs); the network's
// tensors left at their initial values (absent from the file, or another shape there).
struct KpnInitReport {
  int copied = 0;
  std::vector<std::string> rows;
  std::vector<std::string> kept;
};
// Starts `net` from another KPN's weights file (a network pretrained on other objects,
// e.g. models/pretrained/kpn.cnt): every tensor whose name and shape match is copied, the
// backbone and the head alike. The backbone (cfg index <= 74) must match whole, so the
// width must be the same: FormatError naming the file and the tensor otherwise, or when
// the file is not a KPN ('arch'). Where the class count differs, the three output convs
// (weights and biases) get their first 2n + 1 rows, the keypoints and the confidence,
// when n is the same (`rows`); their class rows keep their initial values, as does any
// other head tensor of another shape (`kept`). Nothing is written before every check has
// passed.
KpnInitReport load_kpn_init(const std::string& path, KeypointProposalNet& net);

// Starts `net` from another CullNet's weights file (every tensor; the CullNet has no
// per-object layer, so one trained on other objects fits whole). FormatError naming the
// file for another arch, a missing tensor or a wrong shape (another width), before
// anything is written. Returns the number of tensors copied.
int load_cullnet_init(const std::string& path, CullNetResNet& net);

// Shortest decimal string that parses back to exactly `v`.
std::string format_double(double v);

}  // namespace cullnet::nn::models
