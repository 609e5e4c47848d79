// KeypointProposalNet (KPN): Darknet-53 backbone + YOLOv3's three-scale feature-pyramid
// head, layer for layer as in YOLOv3's reference yolov3.cfg (107 layers, 75 convolutions),
// except that each of the three output convolutions (cfg layers 81, 93, 105) has
// 2n + 1 + c channels and one anchor per cell (CullNet paper, Sec. 3.1):
//   channels 2k, 2k+1  keypoint k's x, y offset      (k = 0 .. n-1)
//   channel  2n        confidence
//   channels 2n+1 ..   the c class scores
// (the contract of pose/proposals.h). Outputs are the raw linear conv outputs; the
// sigmoid/offset decoding belongs to the proposal decoder and the loss.
//
// Layer indices (cfg order, used in tensor names "layers.<i>.conv.weight", ...):
//   0        conv 32 3x3
//   1..74    five stages: stride-2 conv (1, 5, 12, 37, 62) + 1, 2, 8, 8, 4 residual blocks
//            (1x1 conv C/2, 3x3 conv C, shortcut); 52 convs (darknet53.conv.74)
//   75..81   head at S/32: 5 convs (1x1 512, 3x3 1024, ...), 80: 3x3 1024, 81: output conv
//   83, 84   route 79, conv 1x1 256;  85 upsample 2x;  86 route(85, 61)
//   87..93   head at S/16 (256/512), 93: output conv
//   95, 96   route 91, conv 1x1 128;  97 upsample 2x;  98 route(97, 36)
//   99..105  head at S/8 (128/256), 105: output conv
//   82, 94, 106 are Darknet's [yolo] layers: nothing to compute here.
//
// Width multiplier w: every cfg channel count C becomes max(1, round(C * w)); residual
// shortcuts stay consistent because both of their inputs use the same rounded count.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "nn/layer.h"
#include "nn/layers/merge.h"
#include "nn/layers/upsample.h"
#include "nn/models/darknet_conv.h"

namespace cullnet::nn::models {

struct KpnConfig {
  int64_t input_size = 416;  // S, a multiple of 32; outputs are S/32, S/16, S/8
  int64_t keypoints = 9;     // n: the 8 box corners and the centroid
  int64_t classes = 1;       // c
  double width = 1.0;        // channel multiplier; 1.0 is the paper's network
  // How the centre keypoint's offset is decoded (pose/proposals.h): true, the paper's
  // sigmoid, which keeps the centre inside its cell; false, a free offset like the corners',
  // which neighbour cells need to predict the centre (pipeline/kpn_loss.h, cell_radius).
  // Files without the metadata key are the sigmoid form.
  bool sigmoid_centre = true;

  int64_t output_channels() const { return 2 * keypoints + 1 + classes; }
  int64_t channels(int64_t cfg_channels) const;  // max(1, round(cfg_channels * width))
  // Throws std::invalid_argument naming the bad value.
  void validate() const;
};

class KeypointProposalNet {
 public:
  static constexpr int kCfgLayers = 107;  // yolov3.cfg layers 0..106
  static constexpr int kConvs = 75;
  static constexpr int kBackboneConvs = 52;  // darknet53.conv.74
  // cfg indices of the three output convs, in output order.
  static constexpr std::array<int, 3> kOutputLayers = {81, 93, 105};

  explicit KeypointProposalNet(const KpnConfig& config);
  KeypointProposalNet(const KeypointProposalNet&) = delete;
  KeypointProposalNet& operator=(const KeypointProposalNet&) = delete;

  // x: (N, 3, H, W), H and W multiples of 32 (the configured size is only the default).
  // Returns the outputs in order [0] (N, 2n+1+c, H/32, W/32)  cfg layer 81,
  // [1] (N, .., H/16, W/16) layer 93, [2] (N, .., H/8, W/8) layer 105. The tensors are
  // owned by the network and overwritten by the next forward.
  std::array<const Tensor*, 3> forward(const Tensor& x);
  // d_out*: dL/d(output *), shapes as returned by forward. Adds dL/dtheta to every
  // parameter's grad and returns dL/dx (N, 3, H, W), or an empty tensor after
  // set_input_gradient(false). Training mode only.
  const Tensor& backward(const Tensor& d_out0, const Tensor& d_out1, const Tensor& d_out2);
  // Whether backward computes dL/dx (default true); training needs only the parameter
  // gradients, and without dL/dx the first conv skips its backward-data pass.
  void set_input_gradient(bool on);

  // Parameters and BatchNorm buffers under their stable names, in cfg order.
  std::vector<NamedTensor> collect();
  void set_training(bool training);
  bool training() const { return training_; }
  // true: every layer runs its plain reference loops (the tests' independent path);
  // false (default): the fast kernels.
  void set_use_reference(bool on);
  // He init (seeded), BN gamma 1 / beta 0, running stats (0, 1), output biases 0.
  void init(uint64_t seed);

  // The 75 convolutions in cfg order (Darknet .weights order), with their cfg index.
  std::vector<std::pair<int, DarknetConv*>> convs();

  const KpnConfig& config() const { return config_; }
  // 2 x multiply-adds of all convolutions for one forward at (batch, 3, S, S).
  double flops(int64_t batch = 1) const;
  int64_t parameter_count();
  std::map<std::string, std::string> metadata() const;  // see network_file.h

 private:
  struct Residual {
    int a = 0, b = 0;  // 1x1 and 3x3 conv cfg indices; the shortcut is b + 1
    Add add;
    Tensor dx;
  };
  struct Stage {
    int down = 0;  // the stride-2 conv
    std::vector<Residual> blocks;
  };

  DarknetConv& conv(int i) { return *convs_[i]; }
  const Tensor& stage_forward(Stage& s, const Tensor& x);
  const Tensor& stage_backward(Stage& s, const Tensor& dy);
  const Tensor& chain_forward(int first, int last, const Tensor& x);
  const Tensor& chain_backward(int first, int last, const Tensor& dy);

  KpnConfig config_;
  bool training_ = true;
  std::vector<std::unique_ptr<DarknetConv>> convs_;  // by cfg index; null where not a conv
  std::array<Stage, 5> stages_;
  Upsample2x up85_, up97_;
  Concat route86_, route98_;
  // Backward buffers: gradient sums where an activation feeds two consumers.
  Tensor d79_, d91_, d61_, d36_, d85_, d61_route_, d97_, d36_route_;
  Shape input_shape_;
};

}  // namespace cullnet::nn::models
