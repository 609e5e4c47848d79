// Backgrounds for synthetic images and for background replacement during training: a
// random crop of an image from a folder (JPEG/PNG, e.g. SUN397 or PASCAL VOC as in the
// paper), or, when no folder is given, a procedural one (value noise, a linear gradient,
// or random filled shapes). Deterministic for the Rng's state.
#pragma once

#include <string>
#include <vector>

#include "data/random.h"
#include "render/image.h"

namespace cullnet::data {

enum class ProceduralKind { kNoise, kGradient, kShapes };

// (height, width, 3) RGB background of the given kind.
render::Image procedural_background(int width, int height, ProceduralKind kind, Rng& rng);

class BackgroundSource {
 public:
  // Empty `folder`: procedural backgrounds only. Otherwise every .jpg/.jpeg/.png directly in
  // the folder (sorted by name); throws DataError when the folder is missing or has none.
  explicit BackgroundSource(const std::string& folder = "");

  // A (width, height) RGB background: a random crop (at least half of each side) of a
  // random folder image, resized; or a procedural one of a random kind.
  render::Image sample(int width, int height, Rng& rng) const;

  size_t num_files() const { return files_.size(); }

 private:
  std::vector<std::string> files_;
};

}  // namespace cullnet::data
