// Training the keypoint proposal network: `cullnet train-kpn` (CullNet paper Sec. 3.1, 4.1).
//
// Data: a BOP folder (real or `cullnet synth`), read by data/bop.h and served by the
// threaded, deterministic data/loader.h (augmentation as in the paper). Loss: KpnLoss
// (eq. 4-7) with the staged schedule -- `epochs_stage1` epochs of keypoints + class,
// then `epochs_stage2` with every term (paper: 50 + 50). Adam (or the paper's SGD) with
// momentum / beta1 0.9, weight decay 5e-4, lr 3e-3 (SGD: 1e-3) divided by 10 at the given epochs
// (nn/optim/sgd.h).
//
// Files in `out_dir`:
//   kpn_checkpoint.cnt  every `checkpoint_every` iterations and at each epoch end
//                       (weights + SGD state + counters, pipeline/checkpoint.h), atomic
//   kpn.cnt             the final weights (nn::models::load_network reads it)
//   kpn_log.jsonl       one line per logged step: iteration, epoch, stage, lr, loss terms,
//                       images/s
// `resume` continues from kpn_checkpoint.cnt exactly: same batches, same augmentation,
// same losses bit for bit as a run that was never interrupted (the log is cut back to the
// checkpoint's iteration first), checked to be of the same network, seed and global batch
// (pipeline/checkpoint.h). With `max_seconds`, the first steps measure the rate and the
// schedule is fitted to the budget (pipeline/schedule_plan.h): when the epoch schedule does
// not fit, the run is shortened and its stage switch and lr steps keep their fractions of
// it, so a slower machine runs a shorter but complete schedule. The checkpoint records
// the plan, and a resumed run keeps it; the plan itself depends on the measured rate, so
// two budgeted runs are reproducible only given the same plan. A non-finite loss or gradient throws
// TrainingDiverged before the optimiser step, leaving the last good checkpoint in place.
#pragma once

#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

#include "nn/models/kpn.h"
#include "nn/optim/sgd.h"
#include "pipeline/distributed.h"
#include "pipeline/kpn_loss.h"

namespace cullnet::pipeline {

// A loss or gradient became NaN or Inf; the message says where and names the checkpoint
// that is still valid.
class TrainingDiverged : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct KpnTrainOptions {
  std::string dataset;  // BOP root folder
  std::string split = "train";
  std::string out_dir;       // created when missing
  double width = 0.25;       // KPN width multiplier (1.0 = the paper's network)
  int64_t input_size = 416;  // multiple of 32
  int epochs_stage1 = 50;    // keypoints + class only
  int epochs_stage2 = 50;    // all terms
  int batch_size = 16;
  double lr = 3e-3;           // Adam's best measured rate (the paper's SGD: 1e-3)
  std::vector<int> lr_steps;  // epochs at which lr is divided by 10
  int64_t warmup_steps = 0;   // linear lr warm-up over the first steps (nn/optim/step_schedule.h)
  // Adam (nn/optim/sgd.h; momentum is then beta1), or the paper's SGD: trained from
  // scratch, Adam at lr 1e-3 learned far faster (docs/accuracy.md, "Optimiser").
  nn::OptimiserAlgorithm optimiser = nn::OptimiserAlgorithm::kAdam;
  double momentum = 0.9;
  double weight_decay = 5e-4;
  uint64_t seed = 1;
  std::string init_backbone;  // a converted darknet53.conv.74 (.cnt), or empty: from scratch
  // A KPN weights file of the same width to start from (nn/models/network_file.h,
  // load_kpn_init): its backbone and every head tensor of the same shape, e.g. the network
  // pretrained on other objects (models/pretrained/). Not with init_backbone; ignored on
  // resume (the checkpoint holds the weights).
  std::string init;
  int checkpoint_every = 200;  // iterations; also at every epoch end
  int log_every = 1;           // iterations between log lines
  bool resume = false;
  int64_t max_iterations = -1;  // stop after this many iterations in total (<0: no limit)
  double max_seconds = -1;      // time budget (<0: none): the schedule is fitted to it after
                                // a warm-up (above); a hard stop with a checkpoint at the end
  int workers = 2;              // loader threads
  double cache_gb = 4;          // decoded images kept in memory (data/loader.h), GiB
  bool augment = true;
  std::string backgrounds;  // photo folder(s) for background replacement (data/background.h)
  double occlusion = 0.4;   // chance of pasting occluders over the object (0: never)
  // Zoom views (data/augment.h, zoom_view()): the chance that a view is the zoom pass's
  // window around the object (0: never), and the range of the box's share in it. With
  // zoom views the file's `zoom_fill` is the range's middle, else the training images'
  // median box share (pipeline/zoom_window.h). Half the views, at 0.3-0.5: ahead on average
  // over two demo runs each, within the spread of runs (docs/accuracy.md, "Zoom pass").
  double zoom_views = 0.5;
  double zoom_fill_min = 0.3, zoom_fill_max = 0.5;
  // keypoints, stage and sigmoid_centre are set by the trainer. The trainer's default is
  // one ring of neighbour cells (cell_radius 1; 0 is the paper's single cell): on the demo's
  // data, 3125 iterations, the argmax's median 2D error went from 19.6 to 13.1 px
  // (docs/accuracy.md, "Neighbour cells").
  KpnLossOptions loss = with_neighbour_cells(1);
  bool progress = true;  // progress bar on stderr
  // Called with the network's tensors after backward, before the optimiser step (e.g. to
  // average gradients across processes).
  std::function<void(std::vector<nn::NamedTensor>&)> gradient_hook;
  // Data parallelism (pipeline/distributed.h): batch_size is the GLOBAL batch over all
  // ranks of `comm` (null: one process); rank r loads its block of batch_size / ranks
  // images of every global batch. Each forward/backward sees `micro_batch` images (0: the
  // whole per-rank batch); micro-batch gradients are summed, then averaged over all
  // micro-batches of all ranks before every step. BatchNorm statistics are per
  // micro-batch (never exchanged), so 1 process with micro_batch m reproduces P ranks of
  // m images each. Every rank reads the dataset and, on resume, the checkpoint; only
  // rank 0 writes checkpoints, weights, the log and the progress bar.
  int64_t micro_batch = 0;
  // Threaded data parallelism (pipeline/replicas.h): this many copies of the network, each
  // running whole micro-batches on one thread. 0: automatic, one per OpenMP thread when
  // the rank's batch divides into as many micro-batches (micro_batch 0 then means
  // batch / replicas images each); 1: none, the layers share the threads. BatchNorm's
  // statistics are then per micro-batch, as with micro_batch.
  int replicas = 0;
  Communicator* comm = nullptr;
};

struct KpnTrainResult {
  int64_t iterations = 0;            // total optimiser steps (including earlier runs)
  std::vector<KpnLossTerms> losses;  // one per step run by this call
  std::string weights_path;          // kpn.cnt (written when training finished)
  bool finished = false;             // all epochs done (not stopped by a limit)
  // Wall seconds of each step run by this call, from the end of the previous step: the
  // loader's wait, the batch's assembly, forward, loss, backward, update and logging.
  std::vector<double> step_seconds;
  int64_t classes = 0;  // c of the network trained (the dataset's objects)
  int replicas = 1;     // copies of the network the steps ran on (pipeline/replicas.h)
};

KpnTrainResult train_kpn(const KpnTrainOptions& options);

// The bare training step that the loop wraps, for `cullnet train-kpn --benchmark`: the
// median wall seconds over `steps` steps (after 2 untimed ones that touch every buffer) of
// zero_grad + forward + backward (random output gradients) + SGD update of a KPN of
// `config` on a random (batch, 3, S, S) input: what bench_networks' kpn_train_update times,
// at the trainer's network and batch, on `replicas` copies of batch / replicas images each
// (pipeline/replicas.h; 1: one network on all threads).
double bare_kpn_step_seconds(const nn::models::KpnConfig& config, int64_t batch, int steps,
                             int replicas = 1);

// Throws TrainingDiverged unless every parameter gradient is finite.
void check_gradients_finite(const std::vector<nn::NamedTensor>& tensors, int64_t iteration,
                            const std::string& checkpoint);

}  // namespace cullnet::pipeline
