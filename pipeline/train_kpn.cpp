#include "pipeline/train_kpn.h"

#include <omp.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>

#include "data/bop.h"
#include "data/loader.h"
#include "data/random.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"
#include "nn/optim/sgd.h"
#include "pipeline/checkpoint.h"
#include "pipeline/progress.h"
#include "pipeline/replicas.h"
#include "pipeline/schedule_plan.h"
#include "pipeline/train_loop.h"
#include "pipeline/zoom_window.h"

namespace cullnet::pipeline {

void check_gradients_finite(const std::vector<nn::NamedTensor>& tensors, int64_t iteration,
                            const std::string& checkpoint) {
  for (const auto& t : tensors) {
    if (t.param == nullptr) continue;
    const nn::Tensor& g = t.param->grad;
    for (int64_t i = 0; i < g.numel(); ++i)
      if (!std::isfinite(g[i]))
        throw TrainingDiverged("non-finite gradient of '" + t.name + "' at iteration " +
                               std::to_string(iteration) + "; stopped before the update. " +
                               "Last good checkpoint: " + checkpoint);
  }
}

namespace {

Terms terms_of(const KpnLossTerms& t, int stage) {
  Terms out = {{"loss", t.total}, {"kp", t.keypoints}, {"id", t.id}};
  if (stage >= 2) {
    out.push_back({"obj", t.obj});
    out.push_back({"noobj", t.noobj});
  }
  return out;
}

void check_options(const KpnTrainOptions& o) {
  if (o.dataset.empty()) throw std::invalid_argument("train-kpn: no dataset folder given");
  if (o.out_dir.empty()) throw std::invalid_argument("train-kpn: no output folder given");
  if (o.epochs_stage1 < 0 || o.epochs_stage2 < 0 || o.epochs_stage1 + o.epochs_stage2 < 1)
    throw std::invalid_argument("train-kpn: need at least one epoch");
  if (o.batch_size < 1) throw std::invalid_argument("train-kpn: batch size must be >= 1");
  if (o.checkpoint_every < 1 || o.log_every < 1)
    throw std::invalid_argument("train-kpn: checkpoint and log intervals must be >= 1");
  if (!(o.zoom_views >= 0 && o.zoom_views <= 1))
    throw std::invalid_argument("train-kpn: zoom views' chance must be in [0, 1], got " +
                                std::to_string(o.zoom_views));
  if (o.replicas < 0)
    throw std::invalid_argument("train-kpn: replicas must be >= 0 (0: automatic), got " +
                                std::to_string(o.replicas));
  if (!(o.zoom_fill_min > 0 && o.zoom_fill_min <= o.zoom_fill_max && o.zoom_fill_max <= 1))
    throw std::invalid_argument("train-kpn: zoom views' share range [" +
                                std::to_string(o.zoom_fill_min) + ", " +
                                std::to_string(o.zoom_fill_max) + "] must lie in (0, 1]");
  if (!o.init.empty() && !o.init_backbone.empty())
    throw std::invalid_argument("train-kpn: start from --init or --init-backbone, not both");
}

// The micro-batch: as given, or with replicas (pipeline/replicas.h) the rank's batch cut
// into one micro-batch per replica. Automatic replicas need a batch that divides evenly;
// asked-for ones say so when it does not.
BatchPlan kpn_batch_plan(const KpnTrainOptions& o, int ranks) {
  int64_t micro = o.micro_batch;
  const int64_t per_rank = o.batch_size / std::max(1, ranks);
  const int wanted = o.replicas == 0 ? omp_get_max_threads() : o.replicas;
  if (micro == 0 && wanted > 1 && per_rank >= wanted) {
    if (per_rank % wanted == 0)
      micro = per_rank / wanted;
    else if (o.replicas > 1)
      throw std::invalid_argument("train-kpn: the batch of " + std::to_string(per_rank) +
                                  " images per rank does not divide into " +
                                  std::to_string(o.replicas) +
                                  " replicas; choose --batch as a multiple of --replicas or "
                                  "set --micro-batch");
  }
  return make_batch_plan(o.batch_size, ranks, micro);
}

// The training split, which must fill every global batch when there are several ranks.
data::Dataset read_dataset(const KpnTrainOptions& o, Communicator& comm, const BatchPlan& plan) {
  data::Dataset dataset = data::read_bop(o.dataset, o.split);
  if (comm.is_root()) std::fprintf(stderr, "%s\n", data::summary_line(dataset).c_str());
  if (dataset.samples.empty())
    throw std::invalid_argument("train-kpn: split '" + o.split + "' of '" + o.dataset +
                                "' has no images");
  if (comm.size() > 1 && static_cast<int64_t>(dataset.samples.size()) < plan.global)
    throw std::invalid_argument(
        "train-kpn: " + std::to_string(dataset.samples.size()) + " images are fewer than the " +
        "global batch " + std::to_string(plan.global) + "; with " + std::to_string(comm.size()) +
        " ranks every global batch must be full");
  return dataset;
}

nn::models::KpnConfig network_config(const KpnTrainOptions& o, const data::Dataset& dataset) {
  nn::models::KpnConfig cfg;
  cfg.input_size = o.input_size;
  cfg.keypoints = 9;
  cfg.classes = static_cast<int64_t>(dataset.objects.size());
  cfg.width = o.width;
  // Neighbour cells predict a centre outside themselves (pipeline/kpn_loss.h).
  cfg.sigmoid_centre = o.loss.cell_radius == 0;
  cfg.validate();
  return cfg;
}

// The rank's shard of the split in shuffled, augmented batches.
data::LoaderOptions loader_options(const KpnTrainOptions& o, const BatchPlan& plan,
                                   const Communicator& comm, const data::Dataset& dataset) {
  data::LoaderOptions lo;
  lo.width = lo.height = static_cast<int>(o.input_size);
  lo.batch_size = static_cast<int>(plan.per_rank);
  lo.shard_index = comm.rank();
  lo.shard_count = comm.size();
  lo.workers = o.workers;
  lo.cache_bytes = static_cast<size_t>(std::max(0.0, o.cache_gb) * double(size_t{1} << 30));
  lo.shuffle = true;
  lo.drop_last = static_cast<int>(dataset.samples.size()) >= o.batch_size;
  lo.augment = o.augment;
  lo.backgrounds = o.backgrounds;
  lo.augment_options.occlusion_probability = o.occlusion;
  lo.augment_options.zoom_view_probability = o.zoom_views;
  lo.augment_options.zoom_fill_min = o.zoom_fill_min;
  lo.augment_options.zoom_fill_max = o.zoom_fill_max;
  lo.seed = o.seed;
  return lo;
}

// The optimiser, its lr steps counted in iterations (those of the schedule's plan).
nn::SgdOptions optimiser_options(const KpnTrainOptions& o, const std::vector<int64_t>& lr_steps) {
  nn::SgdOptions so;
  so.algorithm = o.optimiser;
  so.momentum = o.momentum;
  so.weight_decay = o.weight_decay;
  so.schedule.lr0 = o.lr;
  so.schedule.gamma = 0.1;
  so.schedule.milestones = lr_steps;
  so.schedule.unit = nn::ScheduleUnit::kIteration;
  so.schedule.warmup_steps = o.warmup_steps;
  return so;
}

void add_terms(KpnLossTerms& sum, const KpnLossTerms& t) {
  sum.total += t.total;
  sum.keypoints += t.keypoints;
  sum.obj += t.obj;
  sum.noobj += t.noobj;
  sum.id += t.id;
  sum.responsible += t.responsible;
}

// One train_kpn call, its objects built in the order they depend on each other.
class KpnTraining {
 public:
  explicit KpnTraining(const KpnTrainOptions& o);
  KpnTrainResult run();

 private:
  // The rank's batch in micro-batches of m images (a final one may be smaller); each one's
  // gradient lands in grad, summed over micro-batches by the accumulator. Returns the loss
  // terms summed over the micro-batches, and their count.
  KpnLossTerms gradient(const data::Batch& batch, int64_t& micro_count);
  // Micro-batch `mb` of `batch` on replica `r`: forward, loss (into micro_terms_[mb]) and
  // backward, the gradient in that replica's grads.
  void micro_step(const data::Batch& batch, int r, int64_t mb);
  // The mean loss over every micro-batch of every rank: all ranks see the same value, so a
  // non-finite loss anywhere stops all of them at the same step.
  void average_loss(KpnLossTerms& terms, int64_t micro_count);
  // The progress bar, and the log every log_every steps.
  void report_step(const KpnLossTerms& terms, int stage, int64_t images, double step_s);
  // The budget (pipeline/schedule_plan.h): the warm-up fixes the plan, refits follow the
  // machine's speed; the first plan is shown on stderr.
  void fit_budget(std::chrono::steady_clock::time_point now);
  // Ends the run after the step just taken: checkpoint, weights, result.
  KpnTrainResult finish(bool finished);

  const KpnTrainOptions& o_;
  const TrainerPlace at_;
  const BatchPlan plan_;
  const data::Dataset dataset_;
  const nn::models::KpnConfig cfg_;
  nn::models::KeypointProposalNet net_;
  std::vector<nn::NamedTensor> tensors_;
  const Checkpointer checkpoint_;
  data::Loader loader_;
  const int epochs_;
  // The schedule in iterations (pipeline/schedule_plan.h): the epoch schedule, or the one
  // a resumed run fixed. With a time budget and no fixed plan yet, the epoch schedule runs
  // for a warm-up and is then fitted to what the budget allows.
  const SchedulePlan full_;
  const TrainCounters peeked_;
  SchedulePlan schedule_;
  nn::Sgd sgd_;
  TrainCounters counters_;
  ProgressBar bar_;
  JsonlLog log_;
  std::chrono::steady_clock::time_point start_;
  BudgetFitter budget_;
  TrainLoop loop_;
  KpnTrainResult result_;
  // What each replica (pipeline/replicas.h) steps: its network (replica 0: net_), its loss
  // and its micro-batch's buffers.
  struct Lane {
    nn::models::KeypointProposalNet* net = nullptr;
    KpnLoss loss;
    nn::Tensor images;  // (m, 3, S, S): the micro-batch, when the batch has several
    std::vector<std::vector<KpnInstance>> instances;
  };
  std::vector<std::unique_ptr<nn::models::KeypointProposalNet>> copies_;  // replicas 1..R-1
  std::vector<Lane> lanes_;
  std::unique_ptr<Replicas> replicas_;
  std::vector<KpnLossTerms> micro_terms_;  // per micro-batch of the step
};

KpnLossOptions loss_options(const KpnTrainOptions& o, const nn::models::KpnConfig& cfg) {
  KpnLossOptions lopt = o.loss;
  lopt.keypoints = cfg.keypoints;
  lopt.sigmoid_centre = cfg.sigmoid_centre;
  return lopt;
}

// The network's initial weights (seeded, a converted backbone or another KPN's file) and
// its training mode; `report`: say what --init copied (once, for the first replica).
// Every replica loads the file: Replicas copies the first one's parameters before each
// step but averages the buffers (BatchNorm's running statistics), so all start from it.
nn::models::KeypointProposalNet& prepare_network(const KpnTrainOptions& o,
                                                 nn::models::KeypointProposalNet& net,
                                                 bool report = true) {
  net.init(o.seed);
  if (!o.init_backbone.empty() && !o.resume) nn::models::load_kpn_backbone(o.init_backbone, net);
  if (!o.init.empty() && !o.resume) {
    const nn::models::KpnInitReport r = nn::models::load_kpn_init(o.init, net);
    if (report && (!o.comm || o.comm->is_root()))
      std::fprintf(stderr,
                   "train-kpn: started from %s: %d tensors copied, the keypoint and confidence "
                   "rows of %zu output tensors (another class count), %zu at their initial "
                   "values\n",
                   o.init.c_str(), r.copied, r.rows.size(), r.kept.size());
  }
  net.set_training(true);
  net.set_input_gradient(false);  // only the parameters learn
  return net;
}

// The batch layout on the root's stderr (with a progress bar, or several ranks); returns
// the time the budget's clock starts: after the setup, unlike train-cull's.
std::chrono::steady_clock::time_point announce(const KpnTrainOptions& o, const BatchPlan& plan,
                                               Communicator& comm) {
  if (comm.is_root() && (o.progress || comm.size() > 1))
    std::fprintf(stderr, "%s; %s\n", batch_report("train-kpn", plan, o.lr).c_str(),
                 comm.description().c_str());
  return std::chrono::steady_clock::now();
}

KpnTraining::KpnTraining(const KpnTrainOptions& o)
    : o_(o),
      at_(o.comm, o.out_dir, "kpn"),
      plan_(kpn_batch_plan(o, at_.comm.size())),
      dataset_(read_dataset(o, at_.comm, plan_)),
      cfg_(network_config(o, dataset_)),
      net_(cfg_),
      tensors_(prepare_network(o, net_).collect()),
      checkpoint_(at_.checkpoint, at_.root ? at_.log : std::string(),
                  {"kpn", o.seed, plan_.global, net_.metadata()}, at_.root),
      loader_(dataset_, loader_options(o, plan_, at_.comm, dataset_)),
      epochs_(o.epochs_stage1 + o.epochs_stage2),
      full_(epoch_plan(loader_.batches_per_epoch(), epochs_, o.epochs_stage1, o.lr_steps)),
      peeked_(checkpoint_.peek(o.resume)),
      schedule_(peeked_.plan.empty() ? full_ : peeked_.plan),
      sgd_(tensors_, optimiser_options(o, schedule_.lr_steps)),
      counters_(checkpoint_.start(o.resume, tensors_, sgd_, at_.comm)),
      bar_("train-kpn", schedule_.iterations, counters_.iteration,
           at_.root && o.progress ? stderr : nullptr),
      log_(at_.root ? at_.log : std::string(), o.resume),
      start_(announce(o, plan_, at_.comm)),
      budget_(o.max_seconds, start_, peeked_.plan, counters_.iteration),
      loop_({"train-kpn", checkpoint_, tensors_, sgd_, counters_, bar_, log_, at_.comm, budget_,
             full_, schedule_}) {
  const bool fit_pending = peeked_.plan.empty() && o.max_seconds >= 0;
  if (!fit_pending) counters_.plan = schedule_;
  result_.classes = cfg_.classes;
  const int replicas = replica_count(o.replicas, plan_.steps, "train-kpn");
  std::vector<std::vector<nn::NamedTensor>> lists = {tensors_};
  lanes_.push_back({&net_, KpnLoss(loss_options(o, cfg_)), {}, {}});
  for (int r = 1; r < replicas; ++r) {
    copies_.push_back(std::make_unique<nn::models::KeypointProposalNet>(cfg_));
    lists.push_back(prepare_network(o, *copies_.back(), false).collect());
    lanes_.push_back({copies_.back().get(), KpnLoss(loss_options(o, cfg_)), {}, {}});
  }
  replicas_ = std::make_unique<Replicas>(std::move(lists));
  result_.replicas = replicas;
  if (at_.root && replicas > 1 && (o.progress || at_.comm.size() > 1))
    std::fprintf(stderr,
                 "train-kpn: %d replicas of the network, one thread each, %lld images "
                 "per micro-batch (pipeline/replicas.h)\n",
                 replicas, static_cast<long long>(plan_.micro));
}

void KpnTraining::micro_step(const data::Batch& batch, int r, int64_t mb) {
  Lane& lane = lanes_[static_cast<size_t>(r)];
  const int64_t n_images = batch.size();
  const int64_t first = mb * plan_.micro, count = std::min(plan_.micro, n_images - first);
  const nn::Tensor* images = &batch.images;
  if (count < n_images) {
    const int64_t floats = batch.images.numel() / n_images;
    lane.images.resize(nn::Shape{count, batch.images.c(), batch.images.h(), batch.images.w()});
    std::copy_n(batch.images.data() + first * floats, count * floats, lane.images.data());
    images = &lane.images;
  }
  lane.instances.assign(static_cast<size_t>(count), {});
  for (int64_t n = 0; n < count; ++n)
    for (const auto& t : batch.targets[static_cast<size_t>(first + n)])
      lane.instances[static_cast<size_t>(n)].push_back({t.keypoints, t.class_index});
  const auto outputs = lane.net->forward(*images);
  micro_terms_[static_cast<size_t>(mb)] = lane.loss.compute(outputs, lane.instances, o_.input_size);
  const auto& g = lane.loss.gradients();
  lane.net->backward(g[0], g[1], g[2]);
}

KpnLossTerms KpnTraining::gradient(const data::Batch& batch, int64_t& micro_count) {
  micro_count = (batch.size() + plan_.micro - 1) / plan_.micro;
  micro_terms_.assign(static_cast<size_t>(micro_count), {});
  replicas_->run(micro_count, [&](int r, int64_t mb) { micro_step(batch, r, mb); });
  KpnLossTerms terms;
  for (const auto& t : micro_terms_) add_terms(terms, t);
  return terms;
}

void KpnTraining::average_loss(KpnLossTerms& terms, int64_t micro_count) {
  std::vector<double> mean = {terms.total, terms.keypoints, terms.obj, terms.noobj, terms.id};
  for (double& v : mean) v /= static_cast<double>(micro_count);
  at_.comm.average(mean);
  terms.total = mean[0], terms.keypoints = mean[1], terms.obj = mean[2];
  terms.noobj = mean[3], terms.id = mean[4];
  if (!std::isfinite(terms.total))
    throw TrainingDiverged(
        "non-finite KPN loss at iteration " + std::to_string(counters_.iteration + 1) + " (epoch " +
        std::to_string(counters_.epoch) + "): keypoints " + std::to_string(terms.keypoints) +
        ", obj " + std::to_string(terms.obj) + ", noobj " + std::to_string(terms.noobj) + ", id " +
        std::to_string(terms.id) + ". Last good checkpoint: " + at_.checkpoint);
}

void KpnTraining::report_step(const KpnLossTerms& terms, int stage, int64_t images, double step_s) {
  const Terms shown = terms_of(terms, stage);
  bar_.update(counters_.iteration, images, shown);
  if (counters_.iteration % o_.log_every != 0) return;
  Terms logged = shown;
  logged.push_back({"lr", sgd_.lr()});
  logged.push_back({"images_per_s", step_s > 0 ? images / step_s : 0});
  if (at_.comm.size() > 1) {
    logged.push_back({"step_s", step_s});
    logged.push_back({"allreduce_s", at_.comm.last_reduce().seconds});
  }
  log_.write(counters_.iteration, counters_.epoch, logged, {{"stage", std::to_string(stage)}});
}

void KpnTraining::fit_budget(std::chrono::steady_clock::time_point now) {
  const auto describe = [&](const SchedulePlan& p) {
    return (p.scaled ? "shortened to " : "the epoch schedule fits: ") + p.describe() +
           (p.scaled ? " (epoch schedule: " + full_.describe() + ")" : std::string());
  };
  if (loop_.fit_budget(now, describe) == BudgetFitter::Fit::kFirst && at_.root)
    std::fprintf(stderr, "\ntrain-kpn: budget %.0f s at %.2f it/s: %s\n", o_.max_seconds,
                 budget_.rate(), describe(schedule_).c_str());
}

KpnTrainResult KpnTraining::finish(bool finished) {
  // The BOP id of each class, so that inference maps an object id to its class
  // (pipeline/kpn_proposer.h; weights_format.md, `object_ids`).
  std::string ids;
  for (int id : loader_.class_ids()) ids += (ids.empty() ? "" : ",") + std::to_string(id);
  // The zoom pass's share (pipeline/zoom_window.h): the middle of the zoom views' range,
  // else the median box share of the training images, the object size this KPN saw most.
  const double share = o_.augment && o_.zoom_views > 0 ? 0.5 * (o_.zoom_fill_min + o_.zoom_fill_max)
                                                       : median_box_share(dataset_);
  nn::models::Metadata extra{{"object_ids", ids}};
  if (share > 0 && share <= 1) {
    char text[32];
    std::snprintf(text, sizeof text, "%.4g", share);
    extra["zoom_fill"] = text;
  }
  loop_.finish([&]() { nn::models::save_network(at_.weights, net_, extra); });
  result_.iterations = counters_.iteration;
  result_.weights_path = at_.weights;
  result_.finished = finished;
  return result_;
}

KpnTrainResult KpnTraining::run() {
  data::Batch batch;
  budget_.start_steps(start_);
  while (counters_.epoch < epochs_ && counters_.iteration < schedule_.iterations) {
    sgd_.set_epoch(counters_.epoch);
    loader_.start_epoch(static_cast<int>(counters_.epoch), static_cast<int>(counters_.batch));
    auto step_start = std::chrono::steady_clock::now();
    while (loader_.next(batch)) {
      // Stage 1 (keypoints + class) until the plan's switch, then every term (eq. 4).
      const int stage =
          schedule_.stage2_iteration >= 0 && counters_.iteration >= schedule_.stage2_iteration ? 2
                                                                                               : 1;
      counters_.stage = stage;
      for (Lane& lane : lanes_) lane.loss.set_stage(stage);
      int64_t micro_count = 0;
      KpnLossTerms terms = gradient(batch, micro_count);
      average_loss(terms, micro_count);
      loop_.update(micro_count, o_.gradient_hook);
      result_.losses.push_back(terms);
      const auto now = std::chrono::steady_clock::now();
      const double step_s = std::chrono::duration<double>(now - step_start).count();
      step_start = now;
      result_.step_seconds.push_back(step_s);
      report_step(terms, stage, batch.size() * at_.comm.size(), step_s);
      if (o_.max_iterations >= 0 && counters_.iteration >= o_.max_iterations) {
        // As if killed here: nothing more is written.
        bar_.finish();
        result_.iterations = counters_.iteration;
        return result_;
      }
      fit_budget(now);
      if (schedule_.scaled && counters_.iteration >= schedule_.iterations) {
        if (at_.root)
          std::fprintf(stderr, "\ntrain-kpn: the budget's schedule finished at iteration %lld\n",
                       static_cast<long long>(counters_.iteration));
        return finish(true);
      }
      loop_.checkpoint_every(o_.checkpoint_every);
      // The plan had a margin; only a machine that slowed down after the warm-up (or a run
      // shorter than the warm-up) stops here, with its schedule unfinished.
      if (loop_.budget_spent(now)) return finish(false);
    }
    loop_.end_epoch();
  }
  return finish(true);
}

}  // namespace

KpnTrainResult train_kpn(const KpnTrainOptions& o) {
  check_options(o);
  return KpnTraining(o).run();
}

double bare_kpn_step_seconds(const nn::models::KpnConfig& config, int64_t batch, int steps,
                             int replicas) {
  if (batch < 1 || steps < 1 || replicas < 1 || batch % replicas != 0)
    throw std::invalid_argument("bare_kpn_step_seconds: batch " + std::to_string(batch) +
                                " and steps " + std::to_string(steps) +
                                " must be >= 1, and the batch a multiple of the " +
                                std::to_string(replicas) + " replicas");
  const int64_t micro = batch / replicas;
  std::vector<std::unique_ptr<nn::models::KeypointProposalNet>> nets;
  std::vector<std::vector<nn::NamedTensor>> lists;
  data::Rng rng(7);
  nn::Tensor x(nn::Shape{micro, 3, config.input_size, config.input_size});
  for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(rng.uniform(0, 1));
  std::array<nn::Tensor, 3> r;
  for (int k = 0; k < replicas; ++k) {
    nets.push_back(std::make_unique<nn::models::KeypointProposalNet>(config));
    nets.back()->init(1);
    nets.back()->set_training(true);
    nets.back()->set_input_gradient(false);
    lists.push_back(nets.back()->collect());
  }
  const auto out = nets[0]->forward(x);
  for (int k = 0; k < 3; ++k) {
    r[static_cast<size_t>(k)] = nn::Tensor(out[static_cast<size_t>(k)]->shape());
    nn::Tensor& g = r[static_cast<size_t>(k)];
    for (int64_t i = 0; i < g.numel(); ++i) g[i] = static_cast<float>(rng.uniform(-1e-3, 1e-3));
  }
  nn::Sgd sgd(lists[0], nn::SgdOptions{});
  Replicas group(lists);
  std::vector<double> seconds;
  for (int s = 0; s < steps + 2; ++s) {
    const auto t0 = std::chrono::steady_clock::now();
    group.run(replicas, [&](int k, int64_t) {
      nets[static_cast<size_t>(k)]->forward(x);
      nets[static_cast<size_t>(k)]->backward(r[0], r[1], r[2]);
    });
    sgd.step();
    if (s >= 2)
      seconds.push_back(
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  std::nth_element(seconds.begin(), seconds.begin() + static_cast<long>(seconds.size() / 2),
                   seconds.end());
  return seconds[seconds.size() / 2];
}

}  // namespace cullnet::pipeline
