// `cullnet train-kpn`: trains the keypoint proposal network (pipeline/train_kpn.h).
#include <omp.h>

#include <algorithm>
#include <cstdio>
#include <memory>
#include <stdexcept>
#include <vector>

#include "commands.h"
#include "data/bop.h"
#include "mpi_args.h"
#include "optimiser_args.h"
#include "pipeline/train_kpn.h"

namespace cullnet::app {

void add_train_kpn_command(CLI::App& app) {
  auto o = std::make_shared<pipeline::KpnTrainOptions>();
  CLI::App* cmd = app.add_subcommand(
      "train-kpn", "Train the keypoint proposal network on a BOP dataset (real or synthetic)");
  cmd->add_option("--data", o->dataset, "BOP dataset root folder")->required();
  cmd->add_option("--split", o->split, "Split to train on")->capture_default_str();
  cmd->add_option("--out", o->out_dir, "Output folder (checkpoint, weights, log)")->required();
  cmd->add_option("--width", o->width, "Channel width multiplier (1.0 = paper)")
      ->capture_default_str();
  cmd->add_option("--input-size", o->input_size, "Network input size (multiple of 32)")
      ->capture_default_str();
  cmd->add_option("--epochs-stage1", o->epochs_stage1, "Epochs of keypoint + class loss")
      ->capture_default_str();
  cmd->add_option("--epochs-stage2", o->epochs_stage2, "Epochs with every loss term")
      ->capture_default_str();
  cmd->add_option("--batch", o->batch_size, "Images per batch (global: over all MPI ranks)")
      ->capture_default_str();
  cmd->add_option("--micro-batch", o->micro_batch,
                  "Images per forward/backward; gradients accumulated over the rank's batch "
                  "(0: all of it)")
      ->capture_default_str();
  cmd->add_option("--replicas", o->replicas,
                  "Copies of the network, each running whole micro-batches on one thread "
                  "(0: one per OpenMP thread when the batch divides; 1: none)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  auto mpi = std::make_shared<MpiArgs>();
  add_mpi_options(cmd, *mpi);
  CLI::Option* lr = cmd->add_option(
      "--lr", o->lr, "Learning rate (default: 3e-3 for Adam, the paper's 1e-3 for SGD)");
  CLI::Option* lr_steps =
      cmd->add_option("--lr-steps", o->lr_steps,
                      "Epochs at which lr is divided by 10 (a,b,..; default: the paper's 50 % "
                      "and 75 % of all epochs)")
          ->delimiter(',');
  auto constant_lr = std::make_shared<bool>(false);
  cmd->add_flag("--constant-lr", *constant_lr, "No lr steps")->excludes(lr_steps);
  cmd->add_option("--warmup", o->warmup_steps,
                  "Steps of linear lr warm-up from lr / steps to lr (0: none)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  auto optimiser = add_optimiser_option(cmd, o->optimiser);
  cmd->add_option("--momentum", o->momentum, "SGD momentum")->capture_default_str();
  cmd->add_option("--weight-decay", o->weight_decay, "SGD weight decay")->capture_default_str();
  cmd->add_option("--seed", o->seed, "Random seed")->capture_default_str();
  auto init_backbone =
      cmd->add_option("--init-backbone", o->init_backbone,
                      "Converted darknet53.conv.74 (.cnt) to start the backbone from");
  cmd->add_option("--init", o->init,
                  "KPN weights file of the same width to start from: its backbone and every head "
                  "tensor of the same shape (the class outputs differ with the class count), e.g. "
                  "models/pretrained/kpn.cnt, trained on other objects (scripts/pretrain.sh); "
                  "ignored with --resume")
      ->excludes(init_backbone);
  cmd->add_option("--checkpoint-every", o->checkpoint_every, "Iterations between checkpoints")
      ->capture_default_str();
  cmd->add_option("--log-every", o->log_every, "Iterations between log lines")
      ->capture_default_str();
  cmd->add_flag("--resume", o->resume, "Continue from <out>/kpn_checkpoint.cnt");
  cmd->add_option("--max-iterations", o->max_iterations,
                  "Stop after this many iterations without writing (testing)");
  cmd->add_option("--max-seconds", o->max_seconds,
                  "Time budget in seconds: after a warm-up the schedule (stage switch, lr steps) "
                  "is shortened to fit it, keeping its fractions");
  cmd->add_option("--workers", o->workers, "Loader threads")->capture_default_str();
  cmd->add_option("--cache-gb", o->cache_gb,
                  "Decoded training images kept in memory, GiB (0: decode every time)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->add_flag("!--no-augment", o->augment, "Disable augmentation");
  cmd->add_option("--backgrounds", o->backgrounds,
                  "Photographs for background replacement and occluders, read recursively "
                  "(JPEG/PNG/WebP; folders separated by ':'); suggested: "
                  "/usr/share/backgrounds/mate/nature (Debian mate-backgrounds, installed by "
                  "scripts/install-deps.sh), plus :/usr/share/wallpapers for more; default: "
                  "procedural backgrounds");
  cmd->add_option("--occlusion", o->occlusion,
                  "Chance of pasting 1-3 occluders over the object (keypoint targets unchanged, "
                  "as in LM-O); 0 disables")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  cmd->add_option("--zoom-views", o->zoom_views,
                  "Chance that a training view is the zoom pass's window around the object "
                  "(infer --zoom); 0 disables")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  cmd->add_option("--zoom-view-fill", o->zoom_fill_min,
                  "Zoom views: the object's keypoint box takes a share drawn from "
                  "[this, --zoom-view-fill-max] of the window")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 1.0));
  cmd->add_option("--zoom-view-fill-max", o->zoom_fill_max, "Zoom views: see --zoom-view-fill")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 1.0));
  cmd->add_option("--lambda-pt", o->loss.lambda_pt, "Keypoint loss weight")->capture_default_str();
  CLI::Option* lambda_obj =
      cmd->add_option("--lambda-obj", o->loss.lambda_obj, "Object confidence loss weight")
          ->capture_default_str();
  CLI::Option* lambda_noobj =
      cmd->add_option("--lambda-noobj", o->loss.lambda_noobj, "No-object confidence loss weight")
          ->capture_default_str();
  auto conf_loss = std::make_shared<std::string>("zero");
  cmd->add_option("--conf-loss", *conf_loss,
                  "No-object confidence target (eq. 6): zero (YOLO-6D; lambda-obj 5, "
                  "lambda-noobj 30) or paper (eq. 1 of each cell's own keypoints; weights 1 "
                  "and 1 unless given)")
      ->check(CLI::IsMember({"zero", "paper"}))
      ->capture_default_str();
  cmd->add_option("--lambda-id", o->loss.lambda_id, "Class loss weight")->capture_default_str();
  cmd->add_option("--cell-radius", o->loss.cell_radius,
                  "Train the keypoints and confidence of every cell within this many cells "
                  "of the responsible one too (0: the paper's one cell; > 0 decodes the "
                  "centre without the sigmoid; docs/accuracy.md, \"Neighbour cells\")")
      ->capture_default_str()
      ->check(CLI::Range(0, 8));
  cmd->add_flag("!--no-progress", o->progress, "No progress bar");
  auto benchmark = std::make_shared<int>(0);
  cmd->add_option(
         "--benchmark", *benchmark,
         "Time N steps of the real loop (after 20 untimed ones, and with the image cache "
         "after the first epoch; --out gets the log and checkpoints, no weights) and N bare "
         "steps of the same network, batch and replicas (forward + backward + update, no "
         "loader or loss), and print both rates")
      ->check(CLI::PositiveNumber);
  cmd->callback([o, mpi, lr_steps, constant_lr, conf_loss, lambda_obj, lambda_noobj, benchmark,
                 optimiser, lr]() {
    o->optimiser = nn::parse_optimiser_algorithm(*optimiser);
    // Adam's rate measured best at 3e-3 of 1e-3, 3e-3 and 1e-2 (docs/accuracy.md,
    // "Optimiser"); SGD keeps the paper's 1e-3.
    if (lr->count() == 0) o->lr = o->optimiser == nn::OptimiserAlgorithm::kAdam ? 3e-3 : 1e-3;
    if (lr_steps->count() == 0 && !*constant_lr) {
      // The paper: lr / 10 at 50 % and 75 % of training (epochs 50 and 75 of 100).
      const int epochs = o->epochs_stage1 + o->epochs_stage2;
      o->lr_steps = {epochs / 2, (3 * epochs) / 4};
    }
    if (*conf_loss == "paper") {
      o->loss.noobj_target = pipeline::KpnConfidenceTarget::kPaper;
      if (lambda_obj->count() == 0) o->loss.lambda_obj = 1.0;
      if (lambda_noobj->count() == 0) o->loss.lambda_noobj = 1.0;
    }
    pipeline::Communicator comm(pipeline::Communicator::Launch::kFromEnvironment, mpi->options());
    o->comm = &comm;
    // Untimed: 20 steps (fresh buffers), and with the image cache on the whole first epoch,
    // which decodes every image: the steps after it are the ones a long run repeats.
    int64_t untimed = 20;
    if (*benchmark > 0) {
      if (o->resume) throw std::invalid_argument("train-kpn: --benchmark and --resume exclude");
      if (o->cache_gb > 0) {
        const int64_t images =
            static_cast<int64_t>(data::read_bop(o->dataset, o->split).samples.size());
        untimed = std::max<int64_t>(untimed, (images + o->batch_size - 1) / o->batch_size);
      }
      o->max_iterations = untimed + *benchmark;
      o->max_seconds = -1;
      o->progress = false;
    }
    const auto r = pipeline::train_kpn(*o);
    if (*benchmark > 0) {
      std::vector<double> loop(
          r.step_seconds.begin() +
              std::min<size_t>(static_cast<size_t>(untimed), r.step_seconds.size()),
          r.step_seconds.end());
      if (loop.empty()) throw std::runtime_error("train-kpn --benchmark: no step was timed");
      std::sort(loop.begin(), loop.end());
      const double loop_s = loop[loop.size() / 2];
      nn::models::KpnConfig cfg;
      cfg.input_size = o->input_size;
      cfg.width = o->width;
      cfg.classes = r.classes;
      const double bare_s =
          pipeline::bare_kpn_step_seconds(cfg, o->batch_size, *benchmark, r.replicas);
      std::printf(
          "train-kpn --benchmark: width %g, input %d, batch %d, %d threads, %d replicas: loop "
          "%.1f images/s (median step %.1f ms over %zu steps), bare step %.1f images/s (%.1f "
          "ms); loop / bare = %.2f\n",
          o->width, static_cast<int>(o->input_size), o->batch_size, omp_get_max_threads(),
          r.replicas, o->batch_size / loop_s, loop_s * 1e3, loop.size(), o->batch_size / bare_s,
          bare_s * 1e3, bare_s / loop_s);
      return;
    }
    o->comm = nullptr;
    if (!comm.is_root()) return;
    std::printf("train-kpn: %lld iterations%s; weights %s\n", static_cast<long long>(r.iterations),
                r.finished ? " (finished)" : "",
                r.weights_path.empty() ? "(not written)" : r.weights_path.c_str());
  });
}

}  // namespace cullnet::app
