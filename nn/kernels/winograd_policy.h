// When Winograd (winograd.h) runs instead of im2col: where it applies at all, and where
// ConvAlgorithm::Auto picks it because it pays (conv_algorithm.h states the rule).
//
// "Used" is the share of the computed 4x4 tile outputs that are outputs of the image
// (1 at 52x52, 0.86 at 26, 0.77 at 14 and 7, 0.69 at 10, 0.66 at 13, 0.39 at 5): below
// it Winograd's 4x fewer multiplications shrink to 4 x used. Few tiles against many
// channels make Winograd read 4x the weights for little work.
#pragma once

#include <cstdint>

#include "nn/kernels/conv_geometry.h"

namespace cullnet::nn {

// Whether the forward pass of g can run as Winograd F(4x4, 3x3).
inline bool winograd_forward_applicable(const ConvGeometry& g) {
  return g.k == 3 && g.stride == 1;
}
// Whether the backward-data pass of g can (padding 2 - p must not be negative).
// Backward-weights can wherever the forward can.
inline bool winograd_backward_data_applicable(const ConvGeometry& g) {
  return winograd_forward_applicable(g) && g.pad <= 2;
}

// Both rules need Cin, Cout >= kMinWinogradChannels.
constexpr int64_t kMinWinogradChannels = 16;

// Weights transformed once and kept (inference forward): the transform is made once, so a
// few tiles suffice, but it must fit the cache limit (see docs/kernels.md, "Winograd in
// inference").
constexpr int64_t kMaxCachedTransformFloats = int64_t{24} << 20;  // 96 MiB
constexpr int64_t kMinTilesInference = 5;
constexpr double kMinUsedInference = 0.6;
constexpr int64_t kMinInferenceWork = int64_t{1} << 16;  // Cin Cout tiles

// Transform per call (training forward, backward-data) and backward-weights (whose GEMMs
// run over the tiles and rewrite Z once per block): U is rebuilt from W every call, which
// needs enough tiles to amortise (docs/kernels.md, "Winograd in training" and "Winograd
// backward-weights").
constexpr int64_t kMinTilesPerCall = 32;
constexpr double kMinUsedPerCall = 0.75;
constexpr int64_t kMinWorkPerCall = int64_t{3} << 16;  // Cin Cout tiles

// Auto's choice for an applicable g: whether Winograd measured faster than im2col on this
// shape, with the transform rebuilt in every call (transform_per_call) or kept.
bool winograd_pays_off(const ConvGeometry& g, bool transform_per_call);

}  // namespace cullnet::nn
