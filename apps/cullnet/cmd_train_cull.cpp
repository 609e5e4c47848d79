// `cullnet train-cull`: trains CullNet on the KPN's proposals (pipeline/train_cull.h).
#include <cstdio>
#include <memory>
#include <string>

#include "commands.h"
#include "mpi_args.h"
#include "optimiser_args.h"
#include "pipeline/train_cull.h"
#include "zoom_args.h"

namespace cullnet::app {

void add_train_cull_command(CLI::App& app) {
  auto o = std::make_shared<pipeline::CullTrainOptions>();
  CLI::App* cmd = app.add_subcommand(
      "train-cull", "Train CullNet to score the KPN's pose proposals (calibrated confidence)");
  cmd->add_option("--data", o->dataset, "BOP dataset root folder")->required();
  cmd->add_option("--split", o->split, "Split to train on")->capture_default_str();
  cmd->add_option("--kpn", o->kpn_weights, "Trained KPN weights (train-kpn's kpn.cnt)")->required();
  cmd->add_option("--out", o->out_dir, "Output folder (checkpoint, weights, log)")->required();
  CLI::Option* object =
      cmd->add_option("--object", o->object_id, "BOP obj_id (0: the first object)");
  cmd->add_flag("--all-objects", o->all_objects,
                "One CullNet for every object of the dataset: each object's proposals, truth "
                "and perturbations, masks from its own mesh (eval --all-objects and infer take "
                "the file once for all)")
      ->excludes(object);
  cmd->add_option("--width", o->width, "CullNet width multiplier (1.0 = ResNet-50)")
      ->capture_default_str();
  cmd->add_option("--patch-size", o->patch_size, "Patch side in pixels")->capture_default_str();
  cmd->add_option("--patch-padding", o->patch_padding,
                  "The crop around each pose's mask grows by this fraction of its box on each "
                  "side (0: the paper's tight crop); stored in the weights file")
      ->capture_default_str();
  cmd->add_option("--k", o->k, "KPN proposals per image")->capture_default_str();
  add_zoom_options(cmd, o->zoom);
  cmd->add_option("--truth-perturbations", o->truth_perturbations,
                  "Poses around the ground truth per image and epoch (besides the truth)")
      ->capture_default_str();
  cmd->add_option("--truth-rotation", o->truth_rotation_deg,
                  "Largest change of each Euler angle of the truth, degrees")
      ->capture_default_str();
  cmd->add_option("--truth-shift-xy", o->truth_shift_xy,
                  "Largest x / y shift of the truth, fraction of the object diameter")
      ->capture_default_str();
  cmd->add_option("--truth-shift-z", o->truth_shift_z,
                  "Largest z shift of the truth, fraction of the object diameter")
      ->capture_default_str();
  cmd->add_flag("!--no-perturbation-spread", o->perturbation_spread,
                "Perturb the truth at the full ranges only (default: each perturbation scaled "
                "by U(0, 1), for targets near 1)");
  cmd->add_flag("--perturb-proposals", o->perturb_proposals,
                "Train on the k proposals and k perturbed copies of them (no truth poses)");
  cmd->add_option("--rotation-noise", o->rotation_noise_deg,
                  "--perturb-proposals: perturbation sigma, degrees")
      ->capture_default_str();
  cmd->add_option("--translation-noise", o->translation_noise,
                  "--perturb-proposals: perturbation sigma, fraction of the distance")
      ->capture_default_str();
  cmd->add_flag("!--no-truth-fallback", o->truth_fallback,
                "Drop images without a valid KPN pose (default: keep them with poses around the "
                "truth)");
  cmd->add_flag("!--no-augment", o->augment,
                "No patch augmentation (default: colour jitter, crop scale and shift)");
  cmd->add_option("--crop-jitter", o->crop_jitter,
                  "Largest crop scale change and shift, fraction of the box")
      ->capture_default_str();
  cmd->add_option("--epochs", o->epochs, "Epochs")->capture_default_str();
  cmd->add_option("--lr-step", o->lr_step, "Epoch from which lr is divided by 10")
      ->capture_default_str();
  cmd->add_option("--batch", o->batch_size, "Patches per batch (global: over all MPI ranks)")
      ->capture_default_str();
  cmd->add_option("--micro-batch", o->micro_batch,
                  "Patches per forward/backward; gradients accumulated over the rank's batch "
                  "(0: all of it)")
      ->capture_default_str();
  cmd->add_option("--replicas", o->replicas,
                  "Copies of CullNet, each running whole micro-batches on one thread (0: one "
                  "per OpenMP thread; 1: none)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  auto mpi = std::make_shared<MpiArgs>();
  add_mpi_options(cmd, *mpi);
  cmd->add_option("--lr", o->lr, "Learning rate")->capture_default_str();
  auto optimiser = add_optimiser_option(cmd, o->optimiser);
  cmd->add_option("--momentum", o->momentum, "SGD momentum")->capture_default_str();
  cmd->add_option("--weight-decay", o->weight_decay, "SGD weight decay")->capture_default_str();
  cmd->add_option("--seed", o->seed, "Random seed")->capture_default_str();
  cmd->add_option("--checkpoint-every", o->checkpoint_every, "Iterations between checkpoints")
      ->capture_default_str();
  cmd->add_option("--log-every", o->log_every, "Iterations between log lines")
      ->capture_default_str();
  cmd->add_flag("--resume", o->resume, "Continue from <out>/cullnet_checkpoint.cnt");
  cmd->add_option("--init", o->init,
                  "CullNet weights file of the same width to start from, e.g. "
                  "models/pretrained/cullnet.cnt, trained on other objects (scripts/pretrain.sh); "
                  "ignored with --resume");
  cmd->add_option("--max-iterations", o->max_iterations,
                  "Stop after this many iterations without writing (testing)");
  cmd->add_option("--max-seconds", o->max_seconds,
                  "Time budget of the training loop: the schedule (iterations, lr step) is "
                  "scaled to fit it");
  cmd->add_flag("!--no-progress", o->progress, "No progress bar");
  cmd->callback([o, mpi, optimiser]() {
    o->optimiser = nn::parse_optimiser_algorithm(*optimiser);
    pipeline::Communicator comm(pipeline::Communicator::Launch::kFromEnvironment, mpi->options());
    o->comm = &comm;
    const auto r = pipeline::train_cull(*o);
    o->comm = nullptr;
    if (!comm.is_root()) return;
    const std::string objects = r.object_images.size() > 1
                                    ? " of " + std::to_string(r.object_images.size()) + " objects"
                                    : "";
    std::printf("train-cull: %lld iterations on %d images%s%s; weights %s\n",
                static_cast<long long>(r.iterations), r.images, objects.c_str(),
                r.finished ? " (finished)" : "",
                r.weights_path.empty() ? "(not written)" : r.weights_path.c_str());
  });
}

}  // namespace cullnet::app
