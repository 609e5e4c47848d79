// Reader for Darknet's own weight files (".weights"), e.g. the ImageNet-pretrained
// darknet53.conv.74 that initialises the KPN backbone in the paper.
//
// Layout (all little-endian, no names or shapes; the order lives in Darknet's parser.c):
//   int32 major, int32 minor, int32 revision,
//   seen: int64 when major * 10 + minor >= 2, else int32   (20- or 16-byte header),
//   then for each [convolutional] layer in cfg order, float32:
//     with batch_normalize: beta (Cout), gamma (Cout), running mean (Cout),
//                           running variance (Cout), kernel (Cout, Cin, k, k)
//     without:              bias (Cout), kernel (Cout, Cin, k, k)
// Files with major or minor > 1000 (Darknet's transposed variant) are rejected.
#pragma once

#include <cstdint>
#include <string>

#include "nn/models/kpn.h"

namespace cullnet::nn::models {

struct DarknetHeader {
  int32_t major = 0, minor = 0, revision = 0;
  int64_t seen = 0;  // images seen in training
  int64_t bytes() const { return major * 10 + minor >= 2 ? 20 : 16; }
};

struct DarknetLoadResult {
  DarknetHeader header;
  int convs_loaded = 0;        // convolutions copied, from cfg layer 0 on
  int last_layer = -1;         // cfg index of the last one loaded
  int64_t trailing_bytes = 0;  // file bytes after the last layer loaded (ignored)
};

// Loads the first `max_convs` convolutions (cfg order) of `path` into `net`.
// max_convs < 0: every whole conv layer the file holds; the file must then end exactly at
// a layer boundary. max_convs >= 0: exactly that many, the file must hold them (the rest
// is ignored). Throws nn::FormatError naming the file, the cfg layer and the counts for a
// short header, a truncated layer or more layers than the network has.
DarknetLoadResult load_darknet_weights(const std::string& path, KeypointProposalNet& net,
                                       int max_convs = -1);

}  // namespace cullnet::nn::models
