#include "pipeline/train_cull.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <memory>

#include "data/augment.h"
#include "data/bop.h"
#include "data/random.h"
#include "nn/io/tensor_file.h"
#include "nn/loss/sigmoid_mse.h"
#include "nn/models/cullnet_resnet.h"
#include "nn/models/network_file.h"
#include "nn/optim/sgd.h"
#include "pipeline/checkpoint.h"
#include "pipeline/pose_estimator.h"
#include "pipeline/progress.h"
#include "pipeline/train_kpn.h"
#include "pose/confidence.h"
#include "pose/rotation.h"
#include "render/patch.h"

namespace cullnet::pipeline {
namespace fs = std::filesystem;

namespace {

struct TrainImage {
  int sample = 0;
  pose::Pose truth;
  std::vector<pose::Pose> proposals;  // valid EPnP poses of the top-k
};

// A random rotation of angle |N(0, sigma)| about a uniform axis, and a translation of
// N(0, (frac * t_z)^2) per axis.
pose::Pose perturb(const pose::Pose& p, double sigma_rad, double frac, data::Rng& rng) {
  Eigen::Vector3d axis(rng.normal(), rng.normal(), rng.normal());
  if (axis.norm() < 1e-12) axis = Eigen::Vector3d::UnitZ();
  axis.normalize();
  const double angle = std::abs(rng.normal()) * sigma_rad;
  pose::Pose q;
  q.R = pose::so3_exp(axis * angle) * p.R;
  const double s = frac * std::abs(p.t.z());
  q.t = p.t + Eigen::Vector3d(rng.normal() * s, rng.normal() * s, rng.normal() * s);
  return q;
}

// A pose around the truth as the CullNet authors' code draws it: each Euler angle
// (z-y-x, camera frame) changed by rot U(-1, 1), x and y by xy U(-1, 1), z by z U(-1, 1)
// (metres); with `spread` the whole change scaled by one factor U(0, 1).
pose::Pose perturb_truth(const pose::Pose& p, double rot, double xy, double z, bool spread,
                         data::Rng& rng) {
  const double f = spread ? rng.uniform() : 1.0;
  const double a = f * rot * rng.uniform(-1, 1), b = f * rot * rng.uniform(-1, 1),
               c = f * rot * rng.uniform(-1, 1);
  pose::Pose q;
  q.R = pose::so3_exp(a * Eigen::Vector3d::UnitZ()) * pose::so3_exp(b * Eigen::Vector3d::UnitY()) *
        pose::so3_exp(c * Eigen::Vector3d::UnitX()) * p.R;
  const double dx = xy * rng.uniform(-1, 1), dy = xy * rng.uniform(-1, 1),
               dz = z * rng.uniform(-1, 1);
  q.t = p.t + f * Eigen::Vector3d(dx, dy, dz);
  return q;
}

int64_t pose_count(const TrainImage& ti, const CullTrainOptions& o) {
  const auto n = static_cast<int64_t>(ti.proposals.size());
  return o.perturb_proposals ? 2 * n : n + 1 + o.truth_perturbations;
}

// The training poses of one image in one epoch (see train_cull.h), drawn from
// (seed, epoch, image) alone so that a resumed run draws the same.
std::vector<pose::Pose> epoch_poses(const TrainImage& ti, const CullTrainOptions& o,
                                    double diameter, int64_t epoch) {
  data::Rng rng(
      data::mix_seed(o.seed, static_cast<uint64_t>(epoch), static_cast<uint64_t>(ti.sample) + 1));
  std::vector<pose::Pose> poses = ti.proposals;
  if (o.perturb_proposals) {
    for (const auto& p : ti.proposals)
      poses.push_back(perturb(p, o.rotation_noise_deg * M_PI / 180, o.translation_noise, rng));
  } else {
    poses.push_back(ti.truth);
    for (int i = 0; i < o.truth_perturbations; ++i)
      poses.push_back(perturb_truth(ti.truth, o.truth_rotation_deg * M_PI / 180,
                                    o.truth_shift_xy * diameter, o.truth_shift_z * diameter,
                                    o.perturbation_spread, rng));
  }
  return poses;
}

// Sec. 4.1 augmentation of one image's patches in one epoch: a colour jitter of the
// image (as the KPN's, data/augment.h) and a random scale and shift of every crop window.
void augment_patches(const CullTrainOptions& o, int64_t epoch, int sample, render::Image& image,
                     size_t poses, std::vector<render::CropJitter>& crops) {
  data::Rng rng(data::mix_seed(o.seed ^ 0xa1167e47ULL, static_cast<uint64_t>(epoch),
                               static_cast<uint64_t>(sample) + 1));
  const double dhue = rng.uniform(-o.hue, o.hue);
  const double sat = rng.scale_factor(o.saturation);
  const double exposure = rng.scale_factor(o.exposure);
  data::color_jitter(image, dhue, sat, exposure);
  crops.resize(poses);
  for (auto& c : crops) {
    c.scale = rng.uniform(1 - o.crop_jitter, 1 + o.crop_jitter);
    c.shift_x = rng.uniform(-o.crop_jitter, o.crop_jitter);
    c.shift_y = rng.uniform(-o.crop_jitter, o.crop_jitter);
  }
}

}  // namespace

CullTrainResult train_cull(const CullTrainOptions& o) {
  // The budget's clock starts here: reading the data and the KPN pass are inside it.
  const auto start = std::chrono::steady_clock::now();
  if (o.dataset.empty() || o.kpn_weights.empty() || o.out_dir.empty())
    throw std::invalid_argument("train-cull: dataset, KPN weights and output folder are required");
  if (o.k < 1 || o.batch_size < 1 || o.epochs < 1 || o.checkpoint_every < 1 || o.log_every < 1 ||
      o.budget_warmup.skip < 0 || o.budget_warmup.measure < 1)
    throw std::invalid_argument(
        "train-cull: k, batch size, epochs, intervals and warm-up steps must be >= 1");
  if (o.truth_perturbations < 0 || !(o.truth_rotation_deg >= 0) || !(o.truth_shift_xy >= 0) ||
      !(o.truth_shift_z >= 0))
    throw std::invalid_argument("train-cull: truth perturbations and their ranges must be >= 0");
  if (o.augment && (!(o.hue >= 0) || !(o.saturation >= 1) || !(o.exposure >= 1) ||
                    !(o.crop_jitter >= 0 && o.crop_jitter < 1)))
    throw std::invalid_argument(
        "train-cull: augmentation needs hue >= 0, saturation and exposure >= 1, crop jitter in "
        "[0, 1)");
  Communicator single_process(Communicator::Launch::kSingleProcess);
  Communicator& comm = o.comm != nullptr ? *o.comm : single_process;
  // A micro-batch at least the rank's batch is no accumulation (the default 32 with a
  // smaller --batch).
  const int64_t micro =
      o.micro_batch >= o.batch_size / std::max(1, comm.size()) ? 0 : o.micro_batch;
  const BatchPlan plan = make_batch_plan(o.batch_size, comm.size(), micro);
  const bool root = comm.is_root();
  const std::string ckpt = (fs::path(o.out_dir) / "cullnet_checkpoint.cnt").string();
  const std::string weights = (fs::path(o.out_dir) / "cullnet.cnt").string();
  const std::string log_path = (fs::path(o.out_dir) / "cullnet_log.jsonl").string();

  const data::Dataset ds = data::read_bop(o.dataset, o.split);
  if (root) std::fprintf(stderr, "%s\n", data::summary_line(ds).c_str());
  if (ds.objects.empty())
    throw std::invalid_argument("train-cull: '" + o.dataset + "' has no objects");
  const int obj = o.object_id > 0 ? o.object_id : ds.objects.begin()->first;
  auto oit = ds.objects.find(obj);
  if (oit == ds.objects.end() || oit->second.model_path.empty())
    throw std::invalid_argument("train-cull: object " + std::to_string(obj) + " has no mesh in '" +
                                o.dataset + "'");

  PoseEstimatorOptions eo;
  eo.k = o.k;
  eo.use_cullnet = false;
  eo.mesh_scale = oit->second.model_scale;
  eo.patch_size = static_cast<int>(o.patch_size);
  eo.class_id = static_cast<int>(std::distance(ds.objects.begin(), oit));
  PoseEstimator estimator(o.kpn_weights, "", oit->second.model_path, eo);
  const Eigen::Matrix3Xd& vertices = estimator.mesh().vertices;
  const double diameter = estimator.object_diameter();  // metres, as the poses

  nn::models::CullNetConfig cfg;
  cfg.input_size = o.patch_size;
  cfg.width = o.width;
  cfg.validate();
  nn::models::CullNetResNet net(cfg);
  net.init(o.seed);
  net.set_training(true);
  net.set_input_gradient(false);  // only the parameters learn
  std::vector<nn::NamedTensor> tensors = net.collect();

  // A budget's plan, once made, is in the checkpoint (TrainCounters::plan): a resumed run
  // finishes it (even without --max-seconds). Read ahead of the optimiser, whose schedule
  // it sets. Resumed (or checked) before the KPN pass, so a bad checkpoint fails fast.
  const Checkpointer checkpoint(ckpt, root ? log_path : std::string(),
                                {"cullnet", o.seed, plan.global, net.metadata()}, root);
  const SchedulePlan stored = checkpoint.peek(o.resume).plan;
  const bool budgeted = !stored.empty() || o.max_seconds >= 0;
  // With a budget the schedule counts iterations: a stored plan's lr step, or none until
  // the warm-up's plan sets it (the epoch schedule's step at 0, should lr_step be 0).
  auto iteration_schedule = [&](const std::vector<int64_t>& lr_steps) {
    nn::StepSchedule sch;
    sch.lr0 = o.lr;
    sch.unit = nn::ScheduleUnit::kIteration;
    sch.milestones = lr_steps;
    return sch;
  };
  nn::SgdOptions so;
  so.algorithm = o.optimiser;
  so.momentum = o.momentum;
  so.weight_decay = o.weight_decay;
  so.schedule.lr0 = o.lr;
  so.schedule.milestones = {o.lr_step};
  if (!stored.empty())
    so.schedule = iteration_schedule(stored.lr_steps);
  else if (budgeted)
    so.schedule =
        iteration_schedule(o.lr_step <= 0 ? std::vector<int64_t>{0} : std::vector<int64_t>{});
  nn::Sgd sgd(tensors, so);
  TrainCounters counters = checkpoint.start(o.resume, tensors, sgd, comm);
  auto save_checkpoint = [&]() { checkpoint.save(tensors, sgd, counters); };

  // The KPN's proposals of every training image, once.
  std::vector<TrainImage> images;
  int fallback_images = 0;
  for (size_t s = 0; s < ds.samples.size(); ++s) {
    const data::Sample& sample = ds.samples[s];
    const data::Instance* inst = nullptr;
    for (const auto& i : sample.instances)
      if (i.obj_id == obj) inst = &i;
    if (inst == nullptr) continue;
    const render::Image img = render::load_image(sample.image_path);
    TrainImage ti;
    ti.sample = static_cast<int>(s);
    ti.truth = inst->pose;
    for (const auto& h : estimator.propose(img, sample.K, o.k))
      if (h.valid) ti.proposals.push_back(h.pose);
    if (ti.proposals.empty() && o.truth_fallback && !o.perturb_proposals) {
      ++fallback_images;  // the truth and its perturbations still make patches
      images.push_back(std::move(ti));
      continue;
    }
    if (ti.proposals.empty() && o.truth_fallback) {
      // No usable proposal (an early, poor KPN): k poses around the ground truth instead,
      // with the noise doubled, so CullNet still sees good and bad poses of this image.
      data::Rng rng(data::mix_seed(o.seed, 0xfa11bacULL, static_cast<uint64_t>(s)));
      for (int i = 0; i < o.k; ++i)
        ti.proposals.push_back(
            perturb(ti.truth, 2 * o.rotation_noise_deg * M_PI / 180, 2 * o.translation_noise, rng));
      ++fallback_images;
    }
    if (!ti.proposals.empty()) images.push_back(std::move(ti));
  }
  if (images.empty())
    throw std::runtime_error("train-cull: the KPN gave no valid pose on any image of '" +
                             o.dataset + "/" + o.split + "'");

  // Patches per epoch: each image gives pose_count() poses.
  int64_t per_epoch_patches = 0;
  for (const auto& ti : images) per_epoch_patches += pose_count(ti, o);
  const int64_t per_epoch = comm.size() > 1 ? plan.batches_per_epoch(per_epoch_patches)
                                            : (per_epoch_patches + o.batch_size - 1) / o.batch_size;
  if (per_epoch == 0)
    throw std::invalid_argument("train-cull: " + std::to_string(per_epoch_patches) +
                                " patches per epoch are fewer than the global batch " +
                                std::to_string(plan.global) + " of " + std::to_string(comm.size()) +
                                " ranks");
  // The epoch schedule in iterations, and the schedule this run follows: a stored plan,
  // or the epoch schedule (fitted to a budget after the warm-up: pipeline/schedule_plan.h).
  const SchedulePlan full = epoch_plan(per_epoch, o.epochs, -1, {o.lr_step});
  SchedulePlan schedule = stored.empty() ? full : stored;
  // A resumed plan without --max-seconds finishes without a clock (max_seconds < 0).
  BudgetFitter budget(o.max_seconds, start, stored, counters.iteration, o.budget_warmup);
  if (!stored.empty()) counters.plan = stored;
  ProgressBar bar("train-cull", schedule.iterations, counters.iteration,
                  root && o.progress ? stderr : nullptr);
  JsonlLog log(root ? log_path : std::string(), o.resume);
  if (root && (o.progress || comm.size() > 1))
    std::fprintf(stderr, "%s; %s\n", batch_report("train-cull", plan, o.lr, false).c_str(),
                 comm.description().c_str());
  CullTrainResult result;
  result.images = static_cast<int>(images.size());
  result.truth_fallback_images = fallback_images;
  if (!stored.empty()) result.plan = stored;
  if (fallback_images > 0 && o.progress && root)
    std::fprintf(stderr,
                 "train-cull: %d of %zu images had no valid KPN pose; used poses around "
                 "the ground truth\n",
                 fallback_images, images.size());

  // The targets of this epoch's poses (eq. 2-3), so a user sees whether they span [0, 1]:
  // a calibrated CullNet can only learn the range it is shown.
  {
    result.target_histogram.assign(10, 0);
    result.target_min = 1, result.target_max = 0;
    for (const auto& ti : images) {
      const data::Sample& sample = ds.samples[static_cast<size_t>(ti.sample)];
      for (const auto& p : epoch_poses(ti, o, diameter, counters.epoch)) {
        const double c = pose::calibrated_confidence(sample.K, vertices, p, ti.truth);
        ++result.target_histogram[static_cast<size_t>(std::clamp(static_cast<int>(c * 10), 0, 9))];
        result.target_min = std::min(result.target_min, c);
        result.target_max = std::max(result.target_max, c);
      }
    }
    if (root && o.progress) {
      std::string bins;
      for (int64_t n : result.target_histogram) bins += " " + std::to_string(n);
      std::fprintf(stderr,
                   "train-cull: %lld patches per epoch (%s); targets in [%.3f, %.3f], per "
                   "0.1 bin from 0:%s\n",
                   static_cast<long long>(per_epoch_patches),
                   o.perturb_proposals ? "k proposals + k perturbed"
                                       : "k proposals + truth + perturbed truth",
                   result.target_min, result.target_max, bins.c_str());
    }
  }
  // "shortened to 900 iterations, lr / 10 at 600 (2.5 epochs)"
  auto describe = [&](const SchedulePlan& p) {
    char epochs[64];
    std::snprintf(epochs, sizeof epochs, " (%.1f epochs)",
                  static_cast<double>(p.iterations) / static_cast<double>(per_epoch));
    return (p.scaled ? "shortened to " : "the epoch schedule fits: ") + p.describe() + epochs;
  };
  const double kpn_pass_s = budget.elapsed_s(std::chrono::steady_clock::now());
  if (!stored.empty() && root && o.progress)
    std::fprintf(stderr, "train-cull: the checkpoint's plan: %s\n", describe(stored).c_str());
  bool plan_done = false;   // the budget's planned iterations are all run (or it is spent)
  bool budget_cut = false;  // the budget was spent before the plan's end

  const int64_t S = o.patch_size, patch_floats = 4 * S * S;
  nn::Tensor batch, target, dlogits;
  GradientAccumulator accumulator;
  std::vector<PoseHypothesis> hyps;
  std::vector<render::CropJitter> crops;
  // Without a budget, the epoch schedule; with one, until it is planned, epochs without
  // end; then its planned iterations.
  auto running = [&]() {
    if (plan_done) return false;
    if (budgeted) return counters.iteration < schedule.iterations;
    return counters.epoch < o.epochs;
  };
  budget.start_steps(std::chrono::steady_clock::now());
  while (running()) {
    sgd.set_epoch(counters.epoch);
    // The epoch's image order: a seeded shuffle (Fisher-Yates).
    std::vector<int> order(images.size());
    for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
    data::Rng shuffle(data::mix_seed(o.seed, static_cast<uint64_t>(counters.epoch), 0x5eedULL));
    for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[shuffle.below(i)]);

    // Skip the patches of the batches already done (resume), then fill batches.
    int64_t skip = counters.batch * o.batch_size;
    int64_t fill = 0;
    batch.resize(nn::Shape{o.batch_size, 4, S, S});
    target.resize(nn::Shape{o.batch_size, 1});
    bool stepping = true;  // false: stop now (run_batch returned false)
    auto run_batch = [&](int64_t n) -> bool {
      // With several ranks, rank r takes rows [r b, (r+1) b) of each full global batch
      // (a partial one is dropped); each part in micro-batches of m rows.
      if (comm.size() > 1 && n < o.batch_size) return true;
      const int64_t row0 = comm.size() > 1 ? comm.rank() * plan.per_rank : 0;
      const int64_t rows = comm.size() > 1 ? plan.per_rank : n;
      const int64_t micro_count = (rows + plan.micro - 1) / plan.micro;
      double loss = 0;
      nn::Tensor xb, tb;
      for (int64_t mb = 0; mb < micro_count; ++mb) {
        const int64_t first = row0 + mb * plan.micro;
        const int64_t count = std::min(plan.micro, row0 + rows - first);
        const nn::Tensor* x = &batch;
        const nn::Tensor* t = &target;
        if (count < o.batch_size) {  // a part of the batch (or the epoch's last, partial one)
          xb.resize(nn::Shape{count, 4, S, S});
          tb.resize(nn::Shape{count, 1});
          std::copy(batch.data() + first * patch_floats,
                    batch.data() + (first + count) * patch_floats, xb.data());
          std::copy(target.data() + first, target.data() + first + count, tb.data());
          x = &xb;
          t = &tb;
        }
        net.forward(*x);
        loss += nn::sigmoid_mse_loss(net.logits(), *t, nullptr,
                                     nn::Normaliser::count(static_cast<double>(count)), dlogits);
        nn::zero_grad(tensors);
        net.backward_logits(dlogits);
        if (micro_count > 1) accumulator.add(tensors);
      }
      if (micro_count > 1) accumulator.finish(tensors);
      // The mean over all micro-batches of all ranks (the same value on every rank).
      std::vector<double> mean = {loss / static_cast<double>(micro_count)};
      comm.average(mean);
      loss = mean[0];
      const int64_t it = counters.iteration + 1;
      if (!std::isfinite(loss))
        throw TrainingDiverged("non-finite CullNet loss at iteration " + std::to_string(it) +
                               ". Last good checkpoint: " + ckpt);
      comm.average_gradients(tensors, static_cast<int>(micro_count));
      check_gradients_finite(tensors, it, ckpt);
      if (o.gradient_hook) o.gradient_hook(tensors);
      const double lr = sgd.lr();
      sgd.step();
      ++counters.iteration;
      ++counters.batch;
      result.losses.push_back(loss);
      const Terms shown = {{"loss", loss}, {"lr", lr}};
      bar.update(counters.iteration, n, shown);
      if (counters.iteration % o.log_every == 0)
        log.write(counters.iteration, counters.epoch, shown);
      if (budgeted) {
        // The budget: the warm-up fixes the plan (stored in the checkpoint at once), refits
        // follow the machine's speed, and a spent budget stops the run with its weights.
        const auto now = std::chrono::steady_clock::now();
        const SchedulePlan before = schedule;
        const BudgetFitter::Fit fit =
            budget.after_step(counters.iteration, now, full, schedule,
                              [&](std::vector<double>& m) { comm.average(m); });
        if (fit != BudgetFitter::Fit::kNone) {
          counters.plan = schedule;
          result.plan = schedule;
          if (schedule.lr_steps != before.lr_steps)
            sgd.set_schedule(iteration_schedule(schedule.lr_steps));
          bar.set_total(schedule.iterations);
          if (root && o.progress && fit == BudgetFitter::Fit::kFirst)
            std::fprintf(stderr,
                         "\ntrain-cull: budget %.0f s (%.0f s of it before the first step) at "
                         "%.2f it/s: %s\n",
                         o.max_seconds, kpn_pass_s, budget.rate(), describe(schedule).c_str());
          log.write(counters.iteration, counters.epoch, {{"rate_it_per_s", budget.rate()}},
                    {{"plan", describe(schedule)}});
          if (fit == BudgetFitter::Fit::kFirst) save_checkpoint();
        }
        if (counters.iteration >= schedule.iterations) {
          plan_done = true;
          stepping = false;
          return false;
        }
        if (any_rank(comm, budget.spent(now))) {
          if (root)
            std::fprintf(stderr, "\n%s\n",
                         budget.stop_message("train-cull", counters.iteration, schedule).c_str());
          plan_done = true;
          budget_cut = true;
          stepping = false;
          return false;
        }
      }
      if (o.max_iterations >= 0 && counters.iteration >= o.max_iterations) {
        stepping = false;
        return false;
      }
      if (counters.iteration % o.checkpoint_every == 0) save_checkpoint();
      return true;
    };

    for (int idx : order) {
      const TrainImage& ti = images[static_cast<size_t>(idx)];
      const int64_t count = pose_count(ti, o);
      if (skip >= count) {
        skip -= count;
        continue;
      }
      const data::Sample& sample = ds.samples[static_cast<size_t>(ti.sample)];
      hyps.clear();
      for (const auto& p : epoch_poses(ti, o, diameter, counters.epoch)) {
        PoseHypothesis h;
        h.valid = true;
        h.pose = p;
        hyps.push_back(h);
      }
      render::Image img = render::load_image(sample.image_path);
      if (o.augment) augment_patches(o, counters.epoch, ti.sample, img, hyps.size(), crops);
      const nn::Tensor& patches =
          estimator.make_patches(img, sample.K, hyps, nullptr, o.augment ? &crops : nullptr);
      for (int64_t i = skip; i < count; ++i) {
        std::copy(patches.data() + i * patch_floats, patches.data() + (i + 1) * patch_floats,
                  batch.data() + fill * patch_floats);
        // Eq. 2-3: the target is the calibrated confidence of the pose.
        target[fill] = static_cast<float>(pose::calibrated_confidence(
            sample.K, vertices, hyps[static_cast<size_t>(i)].pose, ti.truth));
        if (++fill == o.batch_size) {
          fill = 0;
          if (!run_batch(o.batch_size)) break;
        }
      }
      skip = 0;
      if (!stepping) break;
    }
    if (stepping && fill > 0) run_batch(fill);
    if (!stepping && !plan_done) {  // max_iterations: stop, writing nothing more
      bar.finish();
      result.iterations = counters.iteration;
      return result;
    }
    if (plan_done && counters.batch > 0) {  // the plan ends within an epoch
      save_checkpoint();
      break;
    }
    ++counters.epoch;
    counters.batch = 0;
    save_checkpoint();
  }
  bar.finish();
  if (root) nn::models::save_network(weights, net);
  result.iterations = counters.iteration;
  result.weights_path = weights;
  result.finished = !budget_cut;
  return result;
}

}  // namespace cullnet::pipeline
