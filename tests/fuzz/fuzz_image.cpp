// Image decoding as `cullnet infer` does it (render::decode_image, the bytes of
// load_image, then the bilinear resize of PoseEstimator to the KPN input), colour and
// grayscale. A std::runtime_error naming the source or an 8-bit image within the size
// limits (render/image.h); anything else is a bug.
#include <cstdlib>
#include <stdexcept>

#include "data/resample.h"
#include "fuzz_util.h"
#include "render/image.h"

namespace {

void decode(const std::vector<uint8_t>& bytes, bool grayscale) {
  using namespace cullnet;
  try {
    const render::Image im = render::decode_image(bytes, "input.img", grayscale);
    if (im.width < 1 || im.height < 1 || im.width > render::kMaxImageSide ||
        im.height > render::kMaxImageSide || im.channels != (grayscale ? 1 : 3) ||
        im.data.size() != size_t(im.width) * im.height * im.channels)
      std::abort();
    if (!grayscale) data::resize_bilinear(im, 32, 32);
  } catch (const std::runtime_error& e) {
    cullnet::fuzz::expect_named(e, "input.img");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::vector<uint8_t> bytes(data, data + size);
  decode(bytes, false);
  decode(bytes, true);
  return 0;
}
