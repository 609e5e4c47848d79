// Backgrounds for synthetic images and for background replacement during training: a
// random crop of a photograph from a folder tree (the paper uses SUN397 / PASCAL VOC; here
// e.g. the Debian wallpaper photos of mate-backgrounds, scripts/install-deps.sh), or, when
// no folder is given, a procedural one (value noise, a linear gradient, or random filled
// shapes). Deterministic for the Rng's state.
#pragma once

#include <cstddef>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "data/random.h"
#include "render/image.h"

namespace cullnet::data {

enum class ProceduralKind { kNoise, kGradient, kShapes };

// (height, width, 3) RGB background of the given kind.
render::Image procedural_background(int width, int height, ProceduralKind kind, Rng& rng);

struct BackgroundLimits {
  // Images are downscaled on load (area average) so that their long side is at most this:
  // wallpapers come at up to 5K, the crops we take are the size of a network input.
  int max_side = 1024;
  // Decoded images are kept up to this many bytes in all; images past it are decoded again
  // at every use (slower, same result).
  size_t cache_bytes = size_t{1} << 30;
};

class BackgroundSource {
 public:
  // Empty `folders`: procedural backgrounds only. Otherwise one folder, or several
  // separated by ':', read recursively: every .jpg/.jpeg/.png/.webp file, sorted by path,
  // symbolic links to the same file counted once (wallpaper packages link one photo under
  // several resolutions). Files OpenCV does not recognise are skipped with one warning
  // each on stderr. Throws DataError when a folder is missing or no image is left.
  explicit BackgroundSource(const std::string& folders = "", BackgroundLimits limits = {});
  BackgroundSource(const BackgroundSource&) = delete;
  BackgroundSource& operator=(const BackgroundSource&) = delete;

  // A (width, height) RGB background: a random crop (at least half of each side) of a
  // random folder image, resized; or a procedural one of a random kind. Thread-safe. A
  // file that fails to decode (e.g. truncated) is warned about once and from then on
  // replaced by the next decodable file in path order, so the result depends only on the
  // Rng and the folder's contents; throws DataError when none decodes.
  render::Image sample(int width, int height, Rng& rng) const;

  // Decodes (and caches, as far as the cache allows) every file now, on `threads`
  // threads: a trainer calls it before its first step, so that the one-time decoding of
  // the photographs neither slows the warm-up that times its budget nor stalls the
  // loader in the first epoch. Undecodable files are warned about, as in sample().
  void preload(int threads) const;

  size_t num_files() const { return files_.size(); }
  const std::vector<std::string>& files() const { return files_; }
  // The decoded, downscaled RGB image of file i (cached), or null when it does not decode.
  std::shared_ptr<const render::Image> image(size_t i) const;

 private:
  std::vector<std::string> files_;
  BackgroundLimits limits_;
  mutable std::mutex mu_;
  mutable std::vector<std::shared_ptr<const render::Image>> cache_;  // (files)
  mutable std::vector<char> bad_;                                    // (files) 1: no decode
  mutable size_t cached_bytes_ = 0;
};

}  // namespace cullnet::data
