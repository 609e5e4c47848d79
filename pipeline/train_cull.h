// Training CullNet: `cullnet train-cull` (CullNet paper Sec. 3.2-3.3, 4.1).
//
// Training poses, per image (the CullNet authors' code): the trained KPN's top-k
// proposals turned into poses by EPnP (computed once: the KPN is fixed), the ground-truth
// pose, and `truth_perturbations` perturbed copies of it, drawn afresh each epoch (seeded
// by (seed, epoch, image)). The truth and its neighbours give CullNet targets near 1 that
// a weak KPN never proposes, so the scores it learns span the whole range of eq. 2-3.
// The paper's alternative (`perturb_proposals`): the top-k and as many perturbed copies
// of them. Every pose becomes a (4, S, S) RGB + mask patch (render/patch.h), optionally
// augmented (colour jitter of the image, a random scale and shift of the crop window;
// Sec. 4.1); its target is the calibrated confidence of eq. 2-3 against the ground truth
// (pose/confidence.h). Patches are taken in the epoch's image order and cut into batches
// of `batch_size`; CullNet (ResNet-50-GN) is trained with sigmoid + MSE
// (nn/loss/sigmoid_mse.h) and SGD (lr 0.01, divided by 10 after `lr_step` epochs;
// momentum 0.9, weight decay 5e-4).
//
// A time budget (max_seconds, counted from the call's start, so the KPN pass is inside
// it) scales the schedule instead of cutting it, as train-kpn's does
// (pipeline/schedule_plan.h, BudgetFitter): the rate of a warm-up fits the number of
// iterations to the rest of the budget, with the lr step at its fraction lr_step / epochs
// of the run; refits follow a shared machine's speed; a budget still overrun stops the run
// with its checkpoint and weights (finished = false). The plan is stored in the
// checkpoint, so a resumed run finishes the same schedule.
//
// One object, or all of them (all_objects): one CullNet on the patches of every object of
// the dataset, the union of what the per-object runs train on. Per image and object shown
// in it: that object's top-k proposals of its KPN class, its truth and its perturbations;
// the mask channel is rendered from that object's own mesh (which is how the network
// tells the objects apart) and the target uses its own vertices and diameter (eq. 2-3).
// The epoch's shuffle mixes the objects' patches in one order.
//
// Files in out_dir: cullnet_checkpoint.cnt, cullnet.cnt, cullnet_log.jsonl, with the
// checkpoint / resume / divergence behaviour of train-kpn (pipeline/train_kpn.h). A
// checkpoint of one mode is not resumed in the other.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "nn/layer.h"
#include "nn/optim/sgd.h"
#include "pipeline/distributed.h"
#include "pipeline/schedule_plan.h"
#include "pipeline/zoom_window.h"

namespace cullnet::pipeline {

struct CullTrainOptions {
  std::string dataset, split = "train", kpn_weights, out_dir;
  int object_id = 0;  // BOP obj_id; 0: the dataset's first object
  // One CullNet for every object of the dataset (above); object_id must then be 0. Every
  // object needs a mesh, an image in the split and a class of the (multi-class) KPN.
  bool all_objects = false;
  double width = 0.25;  // CullNet width multiplier (1.0 = ResNet-50)
  int64_t patch_size = 112;
  // The crop around each pose's mask grows by this fraction of the box on each side
  // (render::PatchOptions::padding); 0 is the paper's tight crop. Stored in the weights
  // file (metadata `patch_padding`), so inference crops the same way.
  double patch_padding = 0.0;
  // The zoom pass of the KPN's proposals (pipeline/zoom_window.h), as inference will run
  // it: by default the share the KPN file records.
  ZoomOptions zoom;
  int k = 16;  // KPN proposals per image (authors' code: 16 in training; 6 at test time)
  // Poses around the ground truth (authors' code): each Euler angle changed by
  // U(-truth_rotation_deg, +truth_rotation_deg), x and y by U(-1, 1) truth_shift_xy d,
  // z by U(-1, 1) truth_shift_z d (d: the object's diameter, metres like t).
  int truth_perturbations = 15;
  double truth_rotation_deg = 12;
  double truth_shift_xy = 0.1, truth_shift_z = 0.2;
  // Each perturbation scaled as a whole by a factor U(0, 1) (our addition): on LINEMOD-like
  // views (object of 0.1-0.3 m at about 1 m, f about 570 px) the authors' full ranges
  // move the vertices by several to 20 px on average, while eq. 1 exceeds 0.9 only below
  // 1.4 px, so almost no target lies between the truth's 1 and about 0.8. The factor
  // fills that gap and keeps the authors' ranges as the largest perturbations.
  bool perturbation_spread = true;
  // The paper's scheme instead: the k proposals and k perturbed copies of them (a
  // rotation of angle |N(0, rotation_noise_deg)| about a uniform axis, a translation of
  // N(0, (translation_noise t_z)^2) per axis); no truth pose.
  bool perturb_proposals = false;
  double rotation_noise_deg = 10;
  double translation_noise = 0.03;  // fraction of the object's distance
  // perturb_proposals: images where EPnP fails on every proposal get k poses perturbed
  // around the ground truth (twice the noise) instead of being dropped (our addition for
  // early KPNs). Without perturb_proposals such an image keeps its truth poses; false
  // drops it in both schemes.
  bool truth_fallback = true;
  // Patch augmentation (paper Sec. 4.1): per image and epoch a colour jitter of the RGB
  // image (hue shift U(-hue, hue), saturation and exposure factors in [1, s] or their
  // reciprocal), and per patch a crop window scaled by U(1 - crop_jitter, 1 + crop_jitter)
  // and shifted by U(-crop_jitter, crop_jitter) of its size.
  bool augment = true;
  double hue = 0.1, saturation = 1.5, exposure = 1.5, crop_jitter = 0.2;
  int epochs = 15;
  int lr_step = 10;      // lr / 10 from this epoch on
  int batch_size = 128;  // patches (paper: 128), in micro-batches of micro_batch
  double lr = 0.01, momentum = 0.9, weight_decay = 5e-4;
  nn::OptimiserAlgorithm optimiser = nn::OptimiserAlgorithm::kSgd;  // or Adam (nn/optim/sgd.h)
  uint64_t seed = 1;
  int checkpoint_every = 100;  // iterations; also at every epoch end
  int log_every = 1;
  bool resume = false;
  // A CullNet weights file of the same width to start from (nn/models/network_file.h,
  // load_cullnet_init), e.g. the one pretrained on other objects (models/pretrained/);
  // empty: from scratch. Ignored on resume (the checkpoint holds the weights).
  std::string init;
  int64_t max_iterations = -1;  // stop after this many in total, writing nothing (testing)
  // Time budget in seconds from the call's start (< 0: none): the schedule is fitted to
  // it (above); a run still over it stops with a checkpoint and its weights.
  double max_seconds = -1;
  // Steps skipped, then timed, before the plan: CullNet's steps (128 patches) are long and
  // even, so fewer than the KPN's.
  WarmupWindow budget_warmup{3, 15};
  bool progress = true;
  std::function<void(std::vector<nn::NamedTensor>&)> gradient_hook;
  // Data parallelism (pipeline/distributed.h), as in train-kpn: batch_size is the global
  // batch; rank r of `comm` (null: one process) trains on patches [r b, (r+1) b) of every
  // global batch, b = batch_size / ranks, in micro-batches of `micro_batch` (0: b), the
  // gradients averaged over all of them. CullNet has GroupNorm only, so the result does
  // not depend on the split beyond rounding. Every rank computes the KPN proposals and
  // patches of every image (the KPN pass is not split); with several ranks a final
  // partial global batch of an epoch is dropped. Only rank 0 writes files.
  int64_t micro_batch = 32;
  // Threaded data parallelism (pipeline/replicas.h): this many copies of CullNet, each
  // running whole micro-batches on one thread (0: one per OpenMP thread, at most one per
  // micro-batch; 1: none, the layers share the threads). GroupNorm only: the gradient is
  // the same sum, in the same order, as without.
  int replicas = 0;
  Communicator* comm = nullptr;
};

struct CullTrainResult {
  int64_t iterations = 0;
  std::vector<double> losses;  // per step of this call
  std::string weights_path;
  bool finished = false;
  int images = 0;                 // training images used; with all_objects per object shown
  int truth_fallback_images = 0;  // of which without a valid KPN pose
  int64_t patches = 0;            // per epoch
  // Per object trained on (BOP obj_id): its training images and patches per epoch.
  std::map<int, int> object_images;
  std::map<int, int64_t> object_patches;
  // The targets (eq. 2-3) of the first epoch this call ran: 10 bins over [0, 1], extremes.
  std::vector<int64_t> target_histogram;
  double target_min = 0, target_max = 0;
  SchedulePlan plan;  // the budget's plan (empty: none)
};

CullTrainResult train_cull(const CullTrainOptions& options);

}  // namespace cullnet::pipeline
