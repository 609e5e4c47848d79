// Training CullNet: `cullnet train-cull` (CullNet paper Sec. 3.2-3.3, 4.1).
//
// For every training image, the trained KPN's top-k proposals give poses by EPnP
// (computed once: the KPN is fixed); each epoch adds as many again by perturbing those
// poses (a random rotation of angle ~ |N(0, rotation_noise_deg)| about a uniform axis and a
// translation of N(0, (translation_noise * t_z)^2) per axis), seeded by (seed, epoch,
// image). Every pose becomes a (4, S, S) RGB + mask patch (render/patch.h); its target is
// the calibrated confidence of eq. 2-3 against the ground truth (pose/confidence.h).
// Patches are taken in the epoch's image order and cut into batches of `batch_size`;
// CullNet (ResNet-50-GN) is trained with sigmoid + MSE (nn/loss/sigmoid_mse.h) and SGD
// (lr 0.01, divided by 10 after `lr_step` epochs; momentum 0.9, weight decay 5e-4).
//
// Files in out_dir: cullnet_checkpoint.cnt, cullnet.cnt, cullnet_log.jsonl, with the
// checkpoint / resume / divergence behaviour of train-kpn (pipeline/train_kpn.h).
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "nn/layer.h"
#include "pipeline/distributed.h"

namespace cullnet::pipeline {

struct CullTrainOptions {
  std::string dataset, split = "train", kpn_weights, out_dir;
  int object_id = 0;    // BOP obj_id; 0: the dataset's first object
  double width = 0.25;  // CullNet width multiplier (1.0 = ResNet-50)
  int64_t patch_size = 112;
  int k = 6;  // KPN proposals per image (and as many perturbed)
  double rotation_noise_deg = 10;
  double translation_noise = 0.03;  // fraction of the object's distance
  // Images where EPnP fails on every proposal get k poses perturbed around the ground
  // truth (twice the noise) instead of being dropped (our addition for early KPNs).
  bool truth_fallback = true;
  int epochs = 15;
  int lr_step = 10;     // lr / 10 from this epoch on
  int batch_size = 32;  // patches (paper: 128)
  double lr = 0.01, momentum = 0.9, weight_decay = 5e-4;
  uint64_t seed = 1;
  int checkpoint_every = 100;  // iterations; also at every epoch end
  int log_every = 1;
  bool resume = false;
  int64_t max_iterations = -1;  // stop after this many in total, writing nothing (testing)
  double max_seconds = -1;      // time budget: checkpoint, save weights, stop
  bool progress = true;
  std::function<void(std::vector<nn::NamedTensor>&)> gradient_hook;
  // Data parallelism (pipeline/distributed.h), as in train-kpn: batch_size is the global
  // batch; rank r of `comm` (null: one process) trains on patches [r b, (r+1) b) of every
  // global batch, b = batch_size / ranks, in micro-batches of `micro_batch` (0: b), the
  // gradients averaged over all of them. CullNet has GroupNorm only, so the result does
  // not depend on the split beyond rounding. Every rank computes the KPN proposals and
  // patches of every image (the KPN pass is not split); with several ranks a final
  // partial global batch of an epoch is dropped. Only rank 0 writes files.
  int64_t micro_batch = 0;
  Communicator* comm = nullptr;
};

struct CullTrainResult {
  int64_t iterations = 0;
  std::vector<double> losses;  // per step of this call
  std::string weights_path;
  bool finished = false;
  int images = 0;                 // training images used
  int truth_fallback_images = 0;  // of which with poses around the ground truth
};

CullTrainResult train_cull(const CullTrainOptions& options);

}  // namespace cullnet::pipeline
