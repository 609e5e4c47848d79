// CullNet input patches (Gupta et al. 2019, Sec. 3.2): for each pose proposal, the
// tight bounding box of its rendered mask (optionally padded), the same crop of the RGB
// image, both resized to size x size, stacked as 4 channels: normalised RGB and the mask.
//
// Resampling: output pixel (i, j) samples the crop at
//   sx = L + (j + 0.5) (R - L) / size - 0.5   (pixel centres at integers, pose/camera.h)
// where [L, R) is the crop in pixel-EDGE coordinates; likewise sy. RGB is bilinear; the
// mask is nearest (sample floor(sx + 0.5)). Bilinear taps outside the image read the
// mean colour, i.e. 0 after normalisation; the mask is rendered beyond the image edge
// (up to one image size), so its channel continues there.
//
// Normalisation: channel c = (rgb / 255 - mean[c]) / std[c] with ImageNet's statistics
// (mean 0.485 0.456 0.406, std 0.229 0.224 0.225), those of torchvision's pretrained
// ResNet-50 that CullNet starts from. The mask channel is 0 or 1.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "nn/tensor.h"
#include "pose/camera.h"
#include "pose/mesh.h"
#include "render/image.h"
#include "render/mask.h"
#include "render/mask_rasterizer.h"

namespace cullnet::render {

struct PatchOptions {
  int size = 112;        // patch side, pixels
  double padding = 0.0;  // the box grows by this fraction of its width (height) on each side
  std::array<float, 3> mean{0.485f, 0.456f, 0.406f};
  std::array<float, 3> stddev{0.229f, 0.224f, 0.225f};
  double z_near = 0.01;  // metres, for the mask rasteriser
};

enum class PatchStatus : uint8_t {
  kOk = 0,
  kEmptyMask,  // nothing rendered (behind the camera, or farther than an image size off)
  kOffImage,   // rendered, but no mask pixel lies inside the image
};
const char* to_string(PatchStatus s);

// A random change of the crop window, for training-time augmentation of CullNet's
// patches (paper Sec. 4.1: scale and shift by up to 20 %): the padded box is scaled by
// `scale` about its centre, then moved by shift_x (shift_y) times its width (height).
// The RGB and the mask channel see the same window. Identity by default.
struct CropJitter {
  double scale = 1, shift_x = 0, shift_y = 0;
};

struct PatchInfo {
  PatchStatus status = PatchStatus::kEmptyMask;
  PixelBox mask_box;                // tight box of the rendered mask (image coordinates)
  double crop_x0 = 0, crop_y0 = 0;  // the padded crop [x0, x1) x [y0, y1) in pixel-edge
  double crop_x1 = 0, crop_y1 = 0;  // coordinates (may leave the image)
};

class PatchExtractor {
 public:
  explicit PatchExtractor(const PatchOptions& options = {});

  const PatchOptions& options() const { return options_; }
  MaskRasterizer& rasterizer() { return rasterizer_; }

  // Writes the (k, 4, size, size) batch for the k = poses.size() proposals of `mesh` in
  // the RGB image (3 channels) seen through K; info gets one entry per proposal. A
  // proposal that is not kOk gets an all-zero patch. batch and info are resized; their
  // buffers are reused from call to call. Throws std::invalid_argument for a bad image.
  void extract(const Image& rgb, const pose::Mesh& mesh, const pose::Intrinsics& K,
               const std::vector<pose::Pose>& poses, nn::Tensor& batch,
               std::vector<PatchInfo>& info);

  // One proposal's patch from an already rendered mask, into `out` (4 * size * size
  // floats, NCHW order for one sample), its crop window changed by `jitter` (scale > 0).
  // Returns the proposal's info.
  PatchInfo make_patch(const Image& rgb, const Mask& mask, float* out,
                       const CropJitter& jitter = {});

 private:
  struct Tap {
    int i0, i1;    // source indices, -1 when outside the image
    float w0, w1;  // bilinear weights
    int nearest;   // nearest source index for the mask (any integer)
  };
  void make_taps(double lo, double hi, int extent, std::vector<Tap>& taps) const;

  PatchOptions options_;
  MaskRasterizer rasterizer_;
  Mask mask_;
  std::array<std::array<float, 256>, 3> norm_;  // normalised value of each 8-bit level
  std::vector<Tap> xtaps_, ytaps_;
};

}  // namespace cullnet::render
