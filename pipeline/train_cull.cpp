#include "pipeline/train_cull.h"

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <filesystem>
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
#include "pipeline/kpn_proposer.h"
#include "pipeline/pose_estimator.h"
#include "pipeline/progress.h"
#include "pipeline/replicas.h"
#include "pipeline/train_kpn.h"
#include "pipeline/train_loop.h"
#include "pose/confidence.h"
#include "pose/rotation.h"
#include "render/patch.h"

namespace cullnet::pipeline {

namespace {

// One object in one image: a source of patches.
struct TrainImage {
  int sample = 0;
  int object = 0;  // position in the trained objects (CullTraining::estimators_)
  // The key of this pair's random draws (truth perturbations, augmentation, fallback
  // poses): the sample index for one object, as before there were several; with
  // all_objects the object's id in the upper bits too, so two objects of one image draw
  // independently.
  uint64_t stream = 0;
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
  data::Rng rng(data::mix_seed(o.seed, static_cast<uint64_t>(epoch), ti.stream + 1));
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
void augment_patches(const CullTrainOptions& o, int64_t epoch, uint64_t stream,
                     render::Image& image, size_t poses, std::vector<render::CropJitter>& crops) {
  data::Rng rng(data::mix_seed(o.seed ^ 0xa1167e47ULL, static_cast<uint64_t>(epoch), stream + 1));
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
  if (o.all_objects && o.object_id != 0)
    throw std::invalid_argument(
        "train-cull: --all-objects trains one CullNet on every object, --object " +
        std::to_string(o.object_id) + " one on one object: give one of them");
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

// The objects trained on, in id order: the one asked for (the first one by default), or
// with all_objects every object of the dataset; each must have a mesh.
std::vector<int> trained_objects(const CullTrainOptions& o, const data::Dataset& ds) {
  std::vector<int> ids;
  if (o.all_objects)
    ids = data::class_ids(ds);
  else
    ids = {o.object_id > 0 ? o.object_id : ds.objects.begin()->first};
  for (int obj : ids) {
    auto oit = ds.objects.find(obj);
    if (oit == ds.objects.end() || oit->second.model_path.empty())
      throw std::invalid_argument("train-cull: object " + std::to_string(obj) +
                                  " has no mesh in '" + o.dataset + "'");
  }
  return ids;
}

// One estimator per trained object on one KPN (CullNet off: it is what is being trained):
// the KPN proposes, each object's mesh gives its poses' masks and patches.
std::vector<PoseEstimator> make_estimators(const CullTrainOptions& o, const data::Dataset& ds,
                                           const std::vector<int>& ids) {
  auto kpn = std::make_shared<KpnProposer>(o.kpn_weights);
  if (ids.size() > 1 && kpn->classes() <= 1)
    throw std::invalid_argument("train-cull --all-objects: the KPN '" + o.kpn_weights +
                                "' has one class, so it proposes one object, not " +
                                std::to_string(ids.size()));
  std::vector<PoseEstimator> estimators;
  for (int obj : ids) {
    const data::ObjectInfo& info = ds.objects.at(obj);
    PoseEstimatorOptions eo;
    eo.k = o.k;
    eo.use_cullnet = false;
    eo.mesh_scale = info.model_scale;
    eo.patch_size = static_cast<int>(o.patch_size);
    eo.patch_padding = o.patch_padding;
    eo.zoom = o.zoom;
    eo.class_id = data::class_index(ds, obj);
    eo.obj_id = obj;
    estimators.emplace_back(kpn, "", info.model_path, eo);
  }
  return estimators;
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

// The checkpoint's key of an all_objects run: the ids trained on ("1,2").
constexpr const char* kObjectsKey = "train/objects";

std::string id_list(const std::vector<int>& ids) {
  std::string s;
  for (int id : ids) s += (s.empty() ? "" : ",") + std::to_string(id);
  return s;
}

// What a checkpoint must match to be resumed: the network's metadata, the padding and,
// with all_objects, the objects (a one-object checkpoint lacks the key, so it is refused).
nn::models::Metadata run_metadata(const CullTrainOptions& o, nn::models::CullNetResNet& net,
                                  const std::vector<int>& ids) {
  nn::models::Metadata m = net.metadata();
  for (const auto& [k, v] : padding_metadata(o)) m[k] = v;
  if (o.all_objects) m[kObjectsKey] = id_list(ids);
  return m;
}

// The checkpoint's plan (Checkpointer::peek), after refusing the other direction of
// run_metadata's check: a one-object run does not resume an all_objects checkpoint.
SchedulePlan stored_plan(const CullTrainOptions& o, const Checkpointer& checkpoint) {
  const std::string& path = checkpoint.path();
  if (o.resume && !o.all_objects && std::filesystem::exists(path)) {
    const nn::TensorFile file = nn::load_tensor_file(path);
    auto it = file.metadata.find(kObjectsKey);
    if (it != file.metadata.end())
      throw std::invalid_argument(path +
                                  ": checkpoint of a train-cull --all-objects run (objects " +
                                  it->second + "); resume it with --all-objects");
  }
  return checkpoint.peek(o.resume).plan;
}

// The network's initial weights (seeded, or another CullNet's file) and its training mode;
// `report`: say what --init copied (once, for the first replica).
// Every replica loads the file, as train-kpn's do; CullNet has no buffers and Replicas
// copies the first one's parameters before each step, so here it only keeps them alike.
nn::models::CullNetResNet& prepare_network(const CullTrainOptions& o,
                                           nn::models::CullNetResNet& net, bool report = true) {
  net.init(o.seed);
  if (!o.init.empty() && !o.resume) {
    const int copied = nn::models::load_cullnet_init(o.init, net);
    if (report && (!o.comm || o.comm->is_root()))
      std::fprintf(stderr, "train-cull: started from %s: %d tensors copied\n", o.init.c_str(),
                   copied);
  }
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

// The valid poses of one object's proposals in one image; with none valid and
// truth_fallback, poses around the truth instead (or, for truth-based training, the truth
// alone). `fallback`: counts it. Returns false for an image that gives no patch.
bool keep_proposals(const CullTrainOptions& o, const std::vector<PoseHypothesis>& hyps,
                    TrainImage& ti, int& fallback) {
  for (const auto& h : hyps)
    if (h.valid) ti.proposals.push_back(h.pose);
  if (ti.proposals.empty() && o.truth_fallback && !o.perturb_proposals) {
    ++fallback;  // the truth and its perturbations still make patches
    return true;
  }
  if (ti.proposals.empty() && o.truth_fallback) {
    // No usable proposal (an early, poor KPN): k poses around the ground truth instead,
    // with the noise doubled, so CullNet still sees good and bad poses of this image.
    data::Rng rng(data::mix_seed(o.seed, 0xfa11bacULL, ti.stream));
    for (int i = 0; i < o.k; ++i)
      ti.proposals.push_back(
          perturb(ti.truth, 2 * o.rotation_noise_deg * M_PI / 180, 2 * o.translation_noise, rng));
    ++fallback;
  }
  return !ti.proposals.empty();
}

// The proposals of the `count` objects of one image (`slots`, one per object): one KPN
// forward, run by the first object's propose(), then each other object's top-k of its
// class on that forward (propose_from_kpn(); the estimators share the KPN).
void propose_image(const CullTrainOptions& o, std::vector<PoseEstimator>& estimators,
                   const data::Sample& sample, TrainImage* slots, char* kept, size_t count,
                   int& fallback) {
  const render::Image img = render::load_image(sample.image_path);
  for (size_t j = 0; j < count; ++j) {
    PoseEstimator& e = estimators[static_cast<size_t>(slots[j].object)];
    const std::vector<PoseHypothesis> hyps =
        j == 0 ? e.propose(img, sample.K, o.k) : e.propose_from_kpn(img, sample.K, o.k);
    kept[j] = keep_proposals(o, hyps, slots[j], fallback) ? 1 : 0;
  }
}

// The KPN's proposals of every training image of the objects, once: per image, one
// TrainImage per trained object it shows (its last instance). The images are
// independent, so each thread takes whole images with its own estimators and one thread
// in its layers: a batch-1 KPN forward at the trained widths keeps two threads busy
// poorly (docs/kernels.md, "train-cull's KPN pass"). Each image's result depends on it
// alone, so the pass gives the same proposals with any number of threads.
std::vector<TrainImage> propose_all(const CullTrainOptions& o, const data::Dataset& ds,
                                    const std::vector<int>& ids,
                                    std::vector<PoseEstimator>& estimators, int& fallback) {
  std::vector<TrainImage> slots;
  std::vector<size_t> image_start;  // per image with a trained object: its first slot
  for (size_t s = 0; s < ds.samples.size(); ++s) {
    const size_t before = slots.size();
    for (size_t j = 0; j < ids.size(); ++j) {
      const data::Instance* inst = nullptr;
      for (const auto& i : ds.samples[s].instances)
        if (i.obj_id == ids[j]) inst = &i;
      if (inst == nullptr) continue;
      TrainImage ti;
      ti.sample = static_cast<int>(s);
      ti.object = static_cast<int>(j);
      ti.stream = o.all_objects ? (static_cast<uint64_t>(ids[j]) << 32) | s : s;
      ti.truth = inst->pose;
      slots.push_back(std::move(ti));
    }
    if (slots.size() > before) image_start.push_back(before);
  }
  image_start.push_back(slots.size());
  if (o.all_objects)
    for (size_t j = 0; j < ids.size(); ++j)
      if (std::none_of(slots.begin(), slots.end(),
                       [&](const TrainImage& ti) { return ti.object == static_cast<int>(j); }))
        throw std::invalid_argument("train-cull --all-objects: object " + std::to_string(ids[j]) +
                                    " is in no image of '" + o.dataset + "/" + o.split + "'");
  std::vector<char> kept(slots.size(), 0);
  const int n = static_cast<int>(image_start.size()) - 1;
  const int threads = std::max(1, std::min(omp_get_max_threads(), n));
  std::exception_ptr error;
  int fallbacks = 0;
#pragma omp parallel num_threads(threads) reduction(+ : fallbacks)
  {
    omp_set_num_threads(1);  // the layers' own regions inside this thread
    std::vector<PoseEstimator> own;
    std::vector<PoseEstimator>* e = &estimators;
    try {
      if (omp_get_thread_num() > 0) {
        own = make_estimators(o, ds, ids);
        e = &own;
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
        const size_t first = image_start[static_cast<size_t>(i)];
        const size_t count = image_start[static_cast<size_t>(i) + 1] - first;
        propose_image(o, *e, ds.samples[static_cast<size_t>(slots[first].sample)], &slots[first],
                      &kept[first], count, fallbacks);
      } catch (...) {
#pragma omp critical(cull_propose_error)
        if (!error) error = std::current_exception();
      }
    }
  }
  if (error) std::rethrow_exception(error);
  fallback += fallbacks;
  std::vector<TrainImage> images;
  std::vector<int> per_object(ids.size(), 0);
  for (size_t i = 0; i < slots.size(); ++i)
    if (kept[i]) {
      ++per_object[static_cast<size_t>(slots[i].object)];
      images.push_back(std::move(slots[i]));
    }
  for (size_t j = 0; j < ids.size(); ++j)
    if (per_object[j] == 0)
      throw std::runtime_error("train-cull: the KPN gave no valid pose on any image of '" +
                               o.dataset + "/" + o.split + "'" +
                               (o.all_objects ? " of object " + std::to_string(ids[j]) : ""));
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
  // Micro-batch `mb` (rows [first, first + count) of the batch) on replica `r`: forward,
  // loss (into micro_loss_[mb]) and backward, the gradient in that replica's grads.
  void micro_step(int r, int64_t mb, int64_t first, int64_t count);
  // The patches of one image's poses this epoch (hyps_), augmented when asked.
  const nn::Tensor& image_patches(const TrainImage& ti);
  // The mesh vertices and diameter of a TrainImage's object (its targets, eq. 2-3).
  const Eigen::Matrix3Xd& vertices(const TrainImage& ti) const {
    return estimators_[static_cast<size_t>(ti.object)].mesh().vertices;
  }
  double diameter(const TrainImage& ti) const {
    return estimators_[static_cast<size_t>(ti.object)].object_diameter();
  }
  // After a step with a budget: a new plan (stored in the checkpoint at once on the first
  // fit), and the stop at the plan's end or when the budget is spent. False: stop now.
  bool after_budget_step();

  const CullTrainOptions& o_;
  const TrainerPlace at_;
  const BatchPlan plan_;
  const data::Dataset ds_;
  const std::vector<int> ids_;  // the objects trained on
  // One per object, on one KPN: TrainImage::object picks the mesh of a patch's mask and
  // the vertices and diameter (metres, as the poses) of its target.
  std::vector<PoseEstimator> estimators_;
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
  nn::Tensor batch_, target_;
  // What each replica (pipeline/replicas.h) steps: its network (replica 0: net_) and its
  // micro-batch's buffers.
  struct Lane {
    nn::models::CullNetResNet* net = nullptr;
    nn::Tensor x, target, dlogits;
  };
  std::vector<std::unique_ptr<nn::models::CullNetResNet>> copies_;  // replicas 1..R-1
  std::vector<Lane> lanes_;
  std::unique_ptr<Replicas> replicas_;
  std::vector<double> micro_loss_;
  std::vector<float> targets_;  // of one image's poses
  std::vector<PoseHypothesis> hyps_;
  std::vector<render::CropJitter> crops_;
};

CullTraining::CullTraining(const CullTrainOptions& o, std::chrono::steady_clock::time_point start)
    : o_(o),
      at_(o.comm, o.out_dir, "cullnet"),
      plan_(batch_plan(o, at_.comm)),
      ds_(read_dataset(o, at_.comm)),
      ids_(trained_objects(o, ds_)),
      estimators_(make_estimators(o, ds_, ids_)),
      net_(network_config(o)),
      tensors_(prepare_network(o, net_).collect()),
      checkpoint_(at_.checkpoint, at_.root ? at_.log : std::string(),
                  {"cullnet", o.seed, plan_.global, run_metadata(o, net_, ids_)}, at_.root),
      stored_(stored_plan(o, checkpoint_)),
      budgeted_(!stored_.empty() || o.max_seconds >= 0),
      sgd_(tensors_, optimiser_options(o, stored_, budgeted_)),
      counters_(checkpoint_.start(o.resume, tensors_, sgd_, at_.comm)),
      images_(propose_all(o, ds_, ids_, estimators_, fallback_images_)),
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
  const int replicas = replica_count(o.replicas, plan_.steps, "train-cull");
  std::vector<std::vector<nn::NamedTensor>> lists = {tensors_};
  lanes_.push_back({&net_, {}, {}, {}});
  for (int r = 1; r < replicas; ++r) {
    copies_.push_back(std::make_unique<nn::models::CullNetResNet>(network_config(o)));
    lists.push_back(prepare_network(o, *copies_.back(), false).collect());
    lanes_.push_back({copies_.back().get(), {}, {}, {}});
  }
  replicas_ = std::make_unique<Replicas>(std::move(lists));
  if (at_.root && replicas > 1 && (o.progress || at_.comm.size() > 1))
    std::fprintf(stderr,
                 "train-cull: %d replicas of the network, one thread each "
                 "(pipeline/replicas.h)\n",
                 replicas);
  result_.images = static_cast<int>(images_.size());
  result_.truth_fallback_images = fallback_images_;
  result_.patches = per_epoch_patches_;
  for (const auto& ti : images_) {
    const int id = ids_[static_cast<size_t>(ti.object)];
    ++result_.object_images[id];
    result_.object_patches[id] += pose_count(ti, o);
  }
  if (o.all_objects && o.progress && at_.root) {
    std::string each;
    for (const auto& [id, n] : result_.object_images)
      each += (each.empty() ? "" : "; ") + std::string("object ") + std::to_string(id) + ": " +
              std::to_string(n) + " images, " + std::to_string(result_.object_patches[id]) +
              " patches";
    std::fprintf(stderr, "train-cull: one CullNet for %zu objects (%s per epoch)\n", ids_.size(),
                 each.c_str());
  }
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
  // The images side by side on the threads (eq. 2-3 over every vertex of every pose), then
  // counted in order.
  std::vector<std::vector<double>> targets(images_.size());
#pragma omp parallel for schedule(dynamic)
  for (size_t k = 0; k < images_.size(); ++k) {
    const TrainImage& ti = images_[k];
    const data::Sample& sample = ds_.samples[static_cast<size_t>(ti.sample)];
    for (const auto& p : epoch_poses(ti, o_, diameter(ti), counters_.epoch))
      targets[k].push_back(pose::calibrated_confidence(sample.K, vertices(ti), p, ti.truth));
  }
  for (const auto& image : targets)
    for (const double c : image) {
      ++result_.target_histogram[static_cast<size_t>(std::clamp(static_cast<int>(c * 10), 0, 9))];
      result_.target_min = std::min(result_.target_min, c);
      result_.target_max = std::max(result_.target_max, c);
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

void CullTraining::micro_step(int r, int64_t mb, int64_t first, int64_t count) {
  Lane& lane = lanes_[static_cast<size_t>(r)];
  const nn::Tensor* x = &batch_;
  const nn::Tensor* t = &target_;
  if (count < batch_.n()) {  // a part of the batch (or the epoch's last, partial one)
    lane.x.resize(nn::Shape{count, 4, S_, S_});
    lane.target.resize(nn::Shape{count, 1});
    std::copy(batch_.data() + first * patch_floats_,
              batch_.data() + (first + count) * patch_floats_, lane.x.data());
    std::copy(target_.data() + first, target_.data() + first + count, lane.target.data());
    x = &lane.x;
    t = &lane.target;
  }
  lane.net->forward(*x);
  micro_loss_[static_cast<size_t>(mb)] =
      nn::sigmoid_mse_loss(lane.net->logits(), *t, nullptr,
                           nn::Normaliser::count(static_cast<double>(count)), lane.dlogits);
  lane.net->backward_logits(lane.dlogits);
}

double CullTraining::gradient(int64_t n, int64_t& micro_count) {
  // With several ranks, rank r takes rows [r b, (r+1) b) of each full global batch, each
  // part in micro-batches of m rows.
  const int64_t row0 = at_.comm.size() > 1 ? at_.comm.rank() * plan_.per_rank : 0;
  const int64_t rows = at_.comm.size() > 1 ? plan_.per_rank : n;
  micro_count = (rows + plan_.micro - 1) / plan_.micro;
  micro_loss_.assign(static_cast<size_t>(micro_count), 0.0);
  replicas_->run(micro_count, [&](int r, int64_t mb) {
    const int64_t first = row0 + mb * plan_.micro;
    micro_step(r, mb, first, std::min(plan_.micro, row0 + rows - first));
  });
  double loss = 0;
  for (double l : micro_loss_) loss += l;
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
  for (const auto& p : epoch_poses(ti, o_, diameter(ti), counters_.epoch)) {
    PoseHypothesis h;
    h.valid = true;
    h.pose = p;
    hyps_.push_back(h);
  }
  render::Image img = render::load_image(sample.image_path);
  if (o_.augment) augment_patches(o_, counters_.epoch, ti.stream, img, hyps_.size(), crops_);
  return estimators_[static_cast<size_t>(ti.object)].make_patches(img, sample.K, hyps_, nullptr,
                                                                  o_.augment ? &crops_ : nullptr);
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
    // Eq. 2-3: the target is the calibrated confidence of the pose, over every mesh
    // vertex; the poses side by side on the threads (the main thread alone spent 9 % of
    // the loop on them: docs/benchmarks.md, "Replicas").
    targets_.assign(static_cast<size_t>(count), 0.0f);
#pragma omp parallel for schedule(dynamic)
    for (int64_t i = skip; i < count; ++i)
      targets_[static_cast<size_t>(i)] = static_cast<float>(pose::calibrated_confidence(
          sample.K, vertices(ti), hyps_[static_cast<size_t>(i)].pose, ti.truth));
    for (int64_t i = skip; i < count; ++i) {
      std::copy(patches.data() + i * patch_floats_, patches.data() + (i + 1) * patch_floats_,
                batch_.data() + fill * patch_floats_);
      target_[fill] = targets_[static_cast<size_t>(i)];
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
