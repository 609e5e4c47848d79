#include "nn/kernels/winograd_policy.h"

#include "nn/kernels/winograd.h"

namespace cullnet::nn {

bool winograd_pays_off(const ConvGeometry& g, bool transform_per_call) {
  if (g.Cin < kMinWinogradChannels || g.Cout < kMinWinogradChannels) return false;
  const int64_t th = (g.Ho + kWinogradTile - 1) / kWinogradTile;
  const int64_t tw = (g.Wo + kWinogradTile - 1) / kWinogradTile;
  const int64_t tiles = g.N * th * tw;
  // The share of the computed 4x4 tile outputs that are outputs of the image.
  const double used = static_cast<double>(g.Ho * g.Wo) /
                      static_cast<double>(kWinogradTile * kWinogradTile * th * tw);
  if (!transform_per_call)
    return kWinogradPositions * g.Cin * g.Cout <= kMaxCachedTransformFloats &&
           tiles >= kMinTilesInference && used >= kMinUsedInference &&
           g.Cin * g.Cout * tiles >= kMinInferenceWork;
  return tiles >= kMinTilesPerCall && used >= kMinUsedPerCall &&
         g.Cin * g.Cout * tiles >= kMinWorkPerCall;
}

}  // namespace cullnet::nn
