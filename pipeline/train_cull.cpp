#include "pipeline/train_cull.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <map>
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
#include "pipeline/train_loop.h"
#include "pose/confidence.h"
#include "pose/rotation.h"
#include "render/patch.h"

namespace cullnet::pipeline {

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

void check_options(const CullTrainOptions& o) {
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
  if (!(o.patch_padding >= 0 && o.patch_padding <= 1))
    throw std::invalid_argument("train-cull: patch padding must be in [0, 1], got " +
                                std::to_string(o.patch_padding));
}

// A micro-batch at least the rank's batch is no accumulation (the default 32 with a
// smaller --batch).
BatchPlan batch_plan(const CullTrainOptions& o, const Communicator& comm) {
  const int64_t micro =
      o.micro_batch >= o.batch_size / std::max(1, comm.size()) ? 0 : o.micro_batch;
  return make_batch_plan(o.batch_size, comm.size(), micro);
}

data::Dataset read_dataset(const CullTrainOptions& o, const Communicator& comm) {
  data::Dataset ds = data::read_bop(o.dataset, o.split);
  if (comm.is_root()) std::fprintf(stderr, "%s\n", data::summary_line(ds).c_str());
  if (ds.objects.empty())
    throw std::invalid_argument("train-cull: '" + o.dataset + "' has no objects");
  return ds;
}

// The object trained on (the first one by default), which must have a mesh.
std::map<int, data::ObjectInfo>::const_iterator find_object(const CullTrainOptions& o,
                                                            const data::Dataset& ds) {
  const int obj = o.object_id > 0 ? o.object_id : ds.objects.begin()->first;
  auto oit = ds.objects.find(obj);
  if (oit == ds.objects.end() || oit->second.model_path.empty())
    throw std::invalid_argument("train-cull: object " + std::to_string(obj) + " has no mesh in '" +
                                o.dataset + "'");
  return oit;
}

// The KPN that proposes the poses (CullNet off: it is what is being trained).
PoseEstimator make_estimator(const CullTrainOptions& o, const data::Dataset& ds,
                             std::map<int, data::ObjectInfo>::const_iterator oit) {
  PoseEstimatorOptions eo;
  eo.k = o.k;
  eo.use_cullnet = false;
  eo.mesh_scale = oit->second.model_scale;
  eo.patch_size = static_cast<int>(o.patch_size);
  eo.patch_padding = o.patch_padding;
  eo.class_id = data::class_index(ds, oit->first);
  eo.obj_id = oit->first;
  return PoseEstimator(o.kpn_weights, "", oit->second.model_path, eo);
}

nn::models::CullNetConfig network_config(const CullTrainOptions& o) {
  nn::models::CullNetConfig cfg;
  cfg.input_size = o.patch_size;
  cfg.width = o.width;
  cfg.validate();
  return cfg;
}

// The weights file's extra metadata: the crop padding, written only when it is not the
// paper's 0, so that a tight-crop network's file is the same as before the key existed.
nn::models::Metadata padding_metadata(const CullTrainOptions& o) {
  if (o.patch_padding == 0) return {};
  return {{nn::models::kPatchPaddingKey, nn::models::format_double(o.patch_padding)}};
}

// What a checkpoint must match to be resumed: the network's metadata and the padding.
nn::models::Metadata run_metadata(const CullTrainOptions& o, nn::models::CullNetResNet& net) {
  nn::models::Metadata m = net.metadata();
  for (const auto& [k, v] : padding_metadata(o)) m[k] = v;
  return m;
}

nn::models::CullNetResNet& prepare_network(const CullTrainOptions& o,
                                           nn::models::CullNetResNet& net) {
  net.init(o.seed);
  net.set_training(true);
  net.set_input_gradient(false);  // only the parameters learn
  return net;
}

// With a budget the schedule counts iterations: a stored plan's lr step, or none until
// the warm-up's plan sets it (the epoch schedule's step at 0, should lr_step be 0).
nn::StepSchedule iteration_schedule(const CullTrainOptions& o,
                                    const std::vector<int64_t>& lr_steps) {
  nn::StepSchedule sch;
  sch.lr0 = o.lr;
  sch.unit = nn::ScheduleUnit::kIteration;
  sch.milestones = lr_steps;
  return sch;
}

nn::SgdOptions optimiser_options(const CullTrainOptions& o, const SchedulePlan& stored,
                                 bool budgeted) {
  nn::SgdOptions so;
  so.algorithm = o.optimiser;
  so.momentum = o.momentum;
  so.weight_decay = o.weight_decay;
  so.schedule.lr0 = o.lr;
  so.schedule.milestones = {o.lr_step};
  if (!stored.empty())
    so.schedule = iteration_schedule(o, stored.lr_steps);
  else if (budgeted)
    so.schedule =
        iteration_schedule(o, o.lr_step <= 0 ? std::vector<int64_t>{0} : std::vector<int64_t>{});
  return so;
}

// The KPN's proposals of one image; with none valid and truth_fallback, poses around the
// truth instead (or, for truth-based training, the truth alone). `fallback`: counts it.
// Returns false for an image that gives no patch.
bool propose(const CullTrainOptions& o, PoseEstimator& estimator, const data::Sample& sample,
             size_t s, TrainImage& ti, int& fallback) {
  const render::Image img = render::load_image(sample.image_path);
  for (const auto& h : estimator.propose(img, sample.K, o.k))
    if (h.valid) ti.proposals.push_back(h.pose);
  if (ti.proposals.empty() && o.truth_fallback && !o.perturb_proposals) {
    ++fallback;  // the truth and its perturbations still make patches
    return true;
  }
  if (ti.proposals.empty() && o.truth_fallback) {
    // No usable proposal (an early, poor KPN): k poses around the ground truth instead,
    // with the noise doubled, so CullNet still sees good and bad poses of this image.
    data::Rng rng(data::mix_seed(o.seed, 0xfa11bacULL, static_cast<uint64_t>(s)));
    for (int i = 0; i < o.k; ++i)
      ti.proposals.push_back(
          perturb(ti.truth, 2 * o.rotation_noise_deg * M_PI / 180, 2 * o.translation_noise, rng));
    ++fallback;
  }
  return !ti.proposals.empty();
}

// The KPN's proposals of every training image of the object, once. The images are
// independent, so each thread takes whole images with its own estimator and one thread in
// its layers: a batch-1 KPN forward at the trained widths keeps two threads busy poorly
// (docs/kernels.md, "train-cull's KPN pass"). Each image's result depends on it alone, so
// the pass gives the same proposals with any number of threads.
std::vector<TrainImage> propose_all(const CullTrainOptions& o, const data::Dataset& ds,
                                    std::map<int, data::ObjectInfo>::const_iterator oit,
                                    PoseEstimator& estimator, int& fallback) {
  std::vector<TrainImage> slots;
  for (size_t s = 0; s < ds.samples.size(); ++s) {
    const data::Instance* inst = nullptr;
    for (const auto& i : ds.samples[s].instances)
      if (i.obj_id == oit->first) inst = &i;
    if (inst == nullptr) continue;
    TrainImage ti;
    ti.sample = static_cast<int>(s);
    ti.truth = inst->pose;
    slots.push_back(std::move(ti));
  }
  std::vector<char> kept(slots.size(), 0);
  const int n = static_cast<int>(slots.size());
  const int threads = std::max(1, std::min(omp_get_max_threads(), n));
  std::exception_ptr error;
  int fallbacks = 0;
#pragma omp parallel num_threads(threads) reduction(+ : fallbacks)
  {
    omp_set_num_threads(1);  // the layers' own regions inside this thread
    std::unique_ptr<PoseEstimator> own;
    PoseEstimator* e = &estimator;
    try {
      if (omp_get_thread_num() > 0) {
        own = std::make_unique<PoseEstimator>(make_estimator(o, ds, oit));
        e = own.get();
      }
    } catch (...) {
#pragma omp critical(cull_propose_error)
      if (!error) error = std::current_exception();
      e = nullptr;
    }
#pragma omp for schedule(dynamic, 4)
    for (int i = 0; i < n; ++i) {
      if (e == nullptr) continue;
      try {
        const size_t s = static_cast<size_t>(slots[static_cast<size_t>(i)].sample);
        kept[static_cast<size_t>(i)] =
            propose(o, *e, ds.samples[s], s, slots[static_cast<size_t>(i)], fallbacks) ? 1 : 0;
      } catch (...) {
#pragma omp critical(cull_propose_error)
        if (!error) error = std::current_exception();
      }
    }
  }
  if (error) std::rethrow_exception(error);
  fallback += fallbacks;
  std::vector<TrainImage> images;
  for (size_t i = 0; i < slots.size(); ++i)
    if (kept[i]) images.push_back(std::move(slots[i]));
  if (images.empty())
    throw std::runtime_error("train-cull: the KPN gave no valid pose on any image of '" +
                             o.dataset + "/" + o.split + "'");
  return images;
}

// Steps per epoch: each image gives pose_count() patches, in (global) batches.
int64_t steps_per_epoch(const CullTrainOptions& o, const std::vector<TrainImage>& images,
                        const Communicator& comm, const BatchPlan& plan, int64_t& patches) {
  patches = 0;
  for (const auto& ti : images) patches += pose_count(ti, o);
  const int64_t per_epoch = comm.size() > 1 ? plan.batches_per_epoch(patches)
                                            : (patches + o.batch_size - 1) / o.batch_size;
  if (per_epoch == 0)
    throw std::invalid_argument("train-cull: " + std::to_string(patches) +
                                " patches per epoch are fewer than the global batch " +
                                std::to_string(plan.global) + " of " + std::to_string(comm.size()) +
                                " ranks");
  return per_epoch;
}

// The epoch's image order: a seeded shuffle (Fisher-Yates).
std::vector<int> epoch_order(const CullTrainOptions& o, size_t images, int64_t epoch) {
  std::vector<int> order(images);
  for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
  data::Rng shuffle(data::mix_seed(o.seed, static_cast<uint64_t>(epoch), 0x5eedULL));
  for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[shuffle.below(i)]);
  return order;
}

// One train_cull call, its objects built in the order they depend on each other.
class CullTraining {
 public:
  CullTraining(const CullTrainOptions& o, std::chrono::steady_clock::time_point start);
  CullTrainResult run();

 private:
  // The targets of this epoch's poses (eq. 2-3), so a user sees whether they span [0, 1]:
  // a calibrated CullNet can only learn the range it is shown.
  void target_histogram();
  // "shortened to 900 iterations, lr / 10 at 600 (2.5 epochs)"
  std::string describe(const SchedulePlan& p) const;
  // Without a budget, the epoch schedule; with one, until it is planned, epochs without
  // end; then its planned iterations.
  bool running() const;
  // One epoch's patches in batches; false: the run stops within it.
  bool run_epoch();
  // One batch of n patches: its gradient (this rank's rows, in micro-batches) and the
  // update; false: stop now.
  bool run_batch(int64_t n);
  // The mean loss over all micro-batches of all ranks (the same value on every rank) of
  // this rank's part of the batch, its gradient summed in grad; `micro_count`: how many.
  double gradient(int64_t n, int64_t& micro_count);
  // The patches of one image's poses this epoch (hyps_), augmented when asked.
  const nn::Tensor& image_patches(const TrainImage& ti);
  // After a step with a budget: a new plan (stored in the checkpoint at once on the first
  // fit), and the stop at the plan's end or when the budget is spent. False: stop now.
  bool after_budget_step();

  const CullTrainOptions& o_;
  const TrainerPlace at_;
  const BatchPlan plan_;
  const data::Dataset ds_;
  const std::map<int, data::ObjectInfo>::const_iterator oit_;
  PoseEstimator estimator_;
  const Eigen::Matrix3Xd& vertices_;
  const double diameter_;  // metres, as the poses
  nn::models::CullNetResNet net_;
  std::vector<nn::NamedTensor> tensors_;
  // A budget's plan, once made, is in the checkpoint (TrainCounters::plan): a resumed run
  // finishes it (even without --max-seconds). Read ahead of the optimiser, whose schedule
  // it sets. Resumed (or checked) before the KPN pass, so a bad checkpoint fails fast.
  const Checkpointer checkpoint_;
  const SchedulePlan stored_;
  const bool budgeted_;
  nn::Sgd sgd_;
  TrainCounters counters_;
  int fallback_images_ = 0;
  const std::vector<TrainImage> images_;
  int64_t per_epoch_patches_ = 0;
  const int64_t per_epoch_;
  // The epoch schedule in iterations, and the schedule this run follows: a stored plan,
  // or the epoch schedule (fitted to a budget after the warm-up: pipeline/schedule_plan.h).
  const SchedulePlan full_;
  SchedulePlan schedule_;
  // A resumed plan without --max-seconds finishes without a clock (max_seconds < 0).
  BudgetFitter budget_;
  ProgressBar bar_;
  JsonlLog log_;
  TrainLoop loop_;
  CullTrainResult result_;
  double kpn_pass_s_ = 0;
  bool plan_done_ = false;   // the budget's planned iterations are all run (or it is spent)
  bool budget_cut_ = false;  // the budget was spent before the plan's end
  const int64_t S_, patch_floats_;
  nn::Tensor batch_, target_, dlogits_, xb_, tb_;
  GradientAccumulator accumulator_;
  std::vector<PoseHypothesis> hyps_;
  std::vector<render::CropJitter> crops_;
};

CullTraining::CullTraining(const CullTrainOptions& o, std::chrono::steady_clock::time_point start)
    : o_(o),
      at_(o.comm, o.out_dir, "cullnet"),
      plan_(batch_plan(o, at_.comm)),
      ds_(read_dataset(o, at_.comm)),
      oit_(find_object(o, ds_)),
      estimator_(make_estimator(o, ds_, oit_)),
      vertices_(estimator_.mesh().vertices),
      diameter_(estimator_.object_diameter()),
      net_(network_config(o)),
      tensors_(prepare_network(o, net_).collect()),
      checkpoint_(at_.checkpoint, at_.root ? at_.log : std::string(),
                  {"cullnet", o.seed, plan_.global, run_metadata(o, net_)}, at_.root),
      stored_(checkpoint_.peek(o.resume).plan),
      budgeted_(!stored_.empty() || o.max_seconds >= 0),
      sgd_(tensors_, optimiser_options(o, stored_, budgeted_)),
      counters_(checkpoint_.start(o.resume, tensors_, sgd_, at_.comm)),
      images_(propose_all(o, ds_, oit_, estimator_, fallback_images_)),
      per_epoch_(steps_per_epoch(o, images_, at_.comm, plan_, per_epoch_patches_)),
      full_(epoch_plan(per_epoch_, o.epochs, -1, {o.lr_step})),
      schedule_(stored_.empty() ? full_ : stored_),
      budget_(o.max_seconds, start, stored_, counters_.iteration, o.budget_warmup),
      bar_("train-cull", schedule_.iterations, counters_.iteration,
           at_.root && o.progress ? stderr : nullptr),
      log_(at_.root ? at_.log : std::string(), o.resume),
      loop_({"train-cull", checkpoint_, tensors_, sgd_, counters_, bar_, log_, at_.comm, budget_,
             full_, schedule_}),
      S_(o.patch_size),
      patch_floats_(4 * S_ * S_) {
  if (!stored_.empty()) counters_.plan = stored_;
  if (at_.root && (o.progress || at_.comm.size() > 1))
    std::fprintf(stderr, "%s; %s\n", batch_report("train-cull", plan_, o.lr, false).c_str(),
                 at_.comm.description().c_str());
  result_.images = static_cast<int>(images_.size());
  result_.truth_fallback_images = fallback_images_;
  if (!stored_.empty()) result_.plan = stored_;
  if (fallback_images_ > 0 && o.progress && at_.root)
    std::fprintf(stderr,
                 "train-cull: %d of %zu images had no valid KPN pose; used poses around "
                 "the ground truth\n",
                 fallback_images_, images_.size());
  target_histogram();
  kpn_pass_s_ = budget_.elapsed_s(std::chrono::steady_clock::now());
  if (!stored_.empty() && at_.root && o.progress)
    std::fprintf(stderr, "train-cull: the checkpoint's plan: %s\n", describe(stored_).c_str());
}

void CullTraining::target_histogram() {
  result_.target_histogram.assign(10, 0);
  result_.target_min = 1, result_.target_max = 0;
  for (const auto& ti : images_) {
    const data::Sample& sample = ds_.samples[static_cast<size_t>(ti.sample)];
    for (const auto& p : epoch_poses(ti, o_, diameter_, counters_.epoch)) {
      const double c = pose::calibrated_confidence(sample.K, vertices_, p, ti.truth);
      ++result_.target_histogram[static_cast<size_t>(std::clamp(static_cast<int>(c * 10), 0, 9))];
      result_.target_min = std::min(result_.target_min, c);
      result_.target_max = std::max(result_.target_max, c);
    }
  }
  if (!at_.root || !o_.progress) return;
  std::string bins;
  for (int64_t n : result_.target_histogram) bins += " " + std::to_string(n);
  std::fprintf(
      stderr,
      "train-cull: %lld patches per epoch (%s); targets in [%.3f, %.3f], per "
      "0.1 bin from 0:%s\n",
      static_cast<long long>(per_epoch_patches_),
      o_.perturb_proposals ? "k proposals + k perturbed" : "k proposals + truth + perturbed truth",
      result_.target_min, result_.target_max, bins.c_str());
}

std::string CullTraining::describe(const SchedulePlan& p) const {
  char epochs[64];
  std::snprintf(epochs, sizeof epochs, " (%.1f epochs)",
                static_cast<double>(p.iterations) / static_cast<double>(per_epoch_));
  return (p.scaled ? "shortened to " : "the epoch schedule fits: ") + p.describe() + epochs;
}

bool CullTraining::running() const {
  if (plan_done_) return false;
  if (budgeted_) return counters_.iteration < schedule_.iterations;
  return counters_.epoch < o_.epochs;
}

double CullTraining::gradient(int64_t n, int64_t& micro_count) {
  // With several ranks, rank r takes rows [r b, (r+1) b) of each full global batch, each
  // part in micro-batches of m rows.
  const int64_t row0 = at_.comm.size() > 1 ? at_.comm.rank() * plan_.per_rank : 0;
  const int64_t rows = at_.comm.size() > 1 ? plan_.per_rank : n;
  micro_count = (rows + plan_.micro - 1) / plan_.micro;
  double loss = 0;
  for (int64_t mb = 0; mb < micro_count; ++mb) {
    const int64_t first = row0 + mb * plan_.micro;
    const int64_t count = std::min(plan_.micro, row0 + rows - first);
    const nn::Tensor* x = &batch_;
    const nn::Tensor* t = &target_;
    if (count < o_.batch_size) {  // a part of the batch (or the epoch's last, partial one)
      xb_.resize(nn::Shape{count, 4, S_, S_});
      tb_.resize(nn::Shape{count, 1});
      std::copy(batch_.data() + first * patch_floats_,
                batch_.data() + (first + count) * patch_floats_, xb_.data());
      std::copy(target_.data() + first, target_.data() + first + count, tb_.data());
      x = &xb_;
      t = &tb_;
    }
    net_.forward(*x);
    loss += nn::sigmoid_mse_loss(net_.logits(), *t, nullptr,
                                 nn::Normaliser::count(static_cast<double>(count)), dlogits_);
    nn::zero_grad(tensors_);
    net_.backward_logits(dlogits_);
    if (micro_count > 1) accumulator_.add(tensors_);
  }
  if (micro_count > 1) accumulator_.finish(tensors_);
  std::vector<double> mean = {loss / static_cast<double>(micro_count)};
  at_.comm.average(mean);
  loss = mean[0];
  if (!std::isfinite(loss))
    throw TrainingDiverged("non-finite CullNet loss at iteration " +
                           std::to_string(counters_.iteration + 1) +
                           ". Last good checkpoint: " + at_.checkpoint);
  return loss;
}

bool CullTraining::after_budget_step() {
  const auto now = std::chrono::steady_clock::now();
  const BudgetFitter::Fit fit =
      loop_.fit_budget(now, [&](const SchedulePlan& p) { return describe(p); });
  if (fit != BudgetFitter::Fit::kNone) {
    result_.plan = schedule_;
    if (at_.root && o_.progress && fit == BudgetFitter::Fit::kFirst)
      std::fprintf(stderr,
                   "\ntrain-cull: budget %.0f s (%.0f s of it before the first step) at %.2f "
                   "it/s: %s\n",
                   o_.max_seconds, kpn_pass_s_, budget_.rate(), describe(schedule_).c_str());
    if (fit == BudgetFitter::Fit::kFirst) loop_.save_checkpoint();
  }
  if (counters_.iteration >= schedule_.iterations) {
    plan_done_ = true;
    return false;
  }
  if (loop_.budget_spent(now)) {
    plan_done_ = true;
    budget_cut_ = true;
    return false;
  }
  return true;
}

bool CullTraining::run_batch(int64_t n) {
  // With several ranks a partial global batch (the epoch's last) is dropped.
  if (at_.comm.size() > 1 && n < o_.batch_size) return true;
  int64_t micro_count = 0;
  const double loss = gradient(n, micro_count);
  const double lr = sgd_.lr();
  loop_.update(micro_count, o_.gradient_hook);
  result_.losses.push_back(loss);
  const Terms shown = {{"loss", loss}, {"lr", lr}};
  bar_.update(counters_.iteration, n, shown);
  if (counters_.iteration % o_.log_every == 0)
    log_.write(counters_.iteration, counters_.epoch, shown);
  if (budgeted_ && !after_budget_step()) return false;
  if (o_.max_iterations >= 0 && counters_.iteration >= o_.max_iterations) return false;
  loop_.checkpoint_every(o_.checkpoint_every);
  return true;
}

const nn::Tensor& CullTraining::image_patches(const TrainImage& ti) {
  const data::Sample& sample = ds_.samples[static_cast<size_t>(ti.sample)];
  hyps_.clear();
  for (const auto& p : epoch_poses(ti, o_, diameter_, counters_.epoch)) {
    PoseHypothesis h;
    h.valid = true;
    h.pose = p;
    hyps_.push_back(h);
  }
  render::Image img = render::load_image(sample.image_path);
  if (o_.augment) augment_patches(o_, counters_.epoch, ti.sample, img, hyps_.size(), crops_);
  return estimator_.make_patches(img, sample.K, hyps_, nullptr, o_.augment ? &crops_ : nullptr);
}

bool CullTraining::run_epoch() {
  sgd_.set_epoch(counters_.epoch);
  const std::vector<int> order = epoch_order(o_, images_.size(), counters_.epoch);
  // Skip the patches of the batches already done (resume), then fill batches.
  int64_t skip = counters_.batch * o_.batch_size;
  int64_t fill = 0;
  batch_.resize(nn::Shape{o_.batch_size, 4, S_, S_});
  target_.resize(nn::Shape{o_.batch_size, 1});
  for (int idx : order) {
    const TrainImage& ti = images_[static_cast<size_t>(idx)];
    const int64_t count = pose_count(ti, o_);
    if (skip >= count) {
      skip -= count;
      continue;
    }
    const nn::Tensor& patches = image_patches(ti);
    const data::Sample& sample = ds_.samples[static_cast<size_t>(ti.sample)];
    for (int64_t i = skip; i < count; ++i) {
      std::copy(patches.data() + i * patch_floats_, patches.data() + (i + 1) * patch_floats_,
                batch_.data() + fill * patch_floats_);
      // Eq. 2-3: the target is the calibrated confidence of the pose.
      target_[fill] = static_cast<float>(pose::calibrated_confidence(
          sample.K, vertices_, hyps_[static_cast<size_t>(i)].pose, ti.truth));
      if (++fill == o_.batch_size) {
        fill = 0;
        if (!run_batch(o_.batch_size)) return false;
      }
    }
    skip = 0;
  }
  return fill == 0 || run_batch(fill);
}

CullTrainResult CullTraining::run() {
  budget_.start_steps(std::chrono::steady_clock::now());
  while (running()) {
    if (!run_epoch()) {
      if (plan_done_) break;  // the plan ends within an epoch
      // max_iterations: stop, writing nothing more.
      bar_.finish();
      result_.iterations = counters_.iteration;
      return result_;
    }
    loop_.end_epoch();
  }
  loop_.finish([&]() { nn::models::save_network(at_.weights, net_, padding_metadata(o_)); });
  result_.iterations = counters_.iteration;
  result_.weights_path = at_.weights;
  result_.finished = !budget_cut_;
  return result_;
}

}  // namespace

CullTrainResult train_cull(const CullTrainOptions& o) {
  // The budget's clock starts here: reading the data and the KPN pass are inside it.
  const auto start = std::chrono::steady_clock::now();
  check_options(o);
  return CullTraining(o, start).run();
}

}  // namespace cullnet::pipeline
