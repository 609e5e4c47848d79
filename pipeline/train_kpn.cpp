#include "pipeline/train_kpn.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <filesystem>

#include "data/bop.h"
#include "data/loader.h"
#include "data/random.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"
#include "nn/optim/sgd.h"
#include "pipeline/checkpoint.h"
#include "pipeline/progress.h"
#include "pipeline/schedule_plan.h"

namespace cullnet::pipeline {
namespace fs = std::filesystem;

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

}  // namespace

KpnTrainResult train_kpn(const KpnTrainOptions& o) {
  if (o.dataset.empty()) throw std::invalid_argument("train-kpn: no dataset folder given");
  if (o.out_dir.empty()) throw std::invalid_argument("train-kpn: no output folder given");
  if (o.epochs_stage1 < 0 || o.epochs_stage2 < 0 || o.epochs_stage1 + o.epochs_stage2 < 1)
    throw std::invalid_argument("train-kpn: need at least one epoch");
  if (o.batch_size < 1) throw std::invalid_argument("train-kpn: batch size must be >= 1");
  if (o.checkpoint_every < 1 || o.log_every < 1)
    throw std::invalid_argument("train-kpn: checkpoint and log intervals must be >= 1");
  Communicator single_process(Communicator::Launch::kSingleProcess);
  Communicator& comm = o.comm != nullptr ? *o.comm : single_process;
  const BatchPlan plan = make_batch_plan(o.batch_size, comm.size(), o.micro_batch);
  const bool root = comm.is_root();
  const std::string ckpt = (fs::path(o.out_dir) / "kpn_checkpoint.cnt").string();
  const std::string weights = (fs::path(o.out_dir) / "kpn.cnt").string();
  const std::string log_path = (fs::path(o.out_dir) / "kpn_log.jsonl").string();

  const data::Dataset dataset = data::read_bop(o.dataset, o.split);
  if (root) std::fprintf(stderr, "%s\n", data::summary_line(dataset).c_str());
  if (dataset.samples.empty())
    throw std::invalid_argument("train-kpn: split '" + o.split + "' of '" + o.dataset +
                                "' has no images");
  if (comm.size() > 1 && static_cast<int64_t>(dataset.samples.size()) < plan.global)
    throw std::invalid_argument(
        "train-kpn: " + std::to_string(dataset.samples.size()) + " images are fewer than the " +
        "global batch " + std::to_string(plan.global) + "; with " + std::to_string(comm.size()) +
        " ranks every global batch must be full");

  nn::models::KpnConfig cfg;
  cfg.input_size = o.input_size;
  cfg.keypoints = 9;
  cfg.classes = static_cast<int64_t>(dataset.objects.size());
  cfg.width = o.width;
  cfg.validate();
  nn::models::KeypointProposalNet net(cfg);
  net.init(o.seed);
  if (!o.init_backbone.empty() && !o.resume) nn::models::load_kpn_backbone(o.init_backbone, net);
  net.set_training(true);
  net.set_input_gradient(false);  // only the parameters learn
  std::vector<nn::NamedTensor> tensors = net.collect();

  const Checkpointer checkpoint(ckpt, root ? log_path : std::string(),
                                {"kpn", o.seed, plan.global, net.metadata()}, root);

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
  lo.seed = o.seed;
  data::Loader loader(dataset, lo);
  const int epochs = o.epochs_stage1 + o.epochs_stage2;
  const int64_t per_epoch = loader.batches_per_epoch();

  // The schedule in iterations (pipeline/schedule_plan.h): the epoch schedule, or the one a
  // resumed run fixed. With a time budget and no fixed plan yet, the epoch schedule runs
  // for a warm-up and is then fitted to what the budget allows (below).
  const SchedulePlan full = epoch_plan(per_epoch, epochs, o.epochs_stage1, o.lr_steps);
  const TrainCounters peeked = checkpoint.peek(o.resume);
  SchedulePlan schedule = peeked.plan.empty() ? full : peeked.plan;
  const bool fit_pending = peeked.plan.empty() && o.max_seconds >= 0;

  nn::SgdOptions so;
  so.algorithm = o.optimiser;
  so.momentum = o.momentum;
  so.weight_decay = o.weight_decay;
  so.schedule.lr0 = o.lr;
  so.schedule.gamma = 0.1;
  so.schedule.milestones = schedule.lr_steps;
  so.schedule.unit = nn::ScheduleUnit::kIteration;
  so.schedule.warmup_steps = o.warmup_steps;
  nn::Sgd sgd(tensors, so);

  TrainCounters counters = checkpoint.start(o.resume, tensors, sgd, comm);
  if (!fit_pending) counters.plan = schedule;
  auto save_checkpoint = [&]() { checkpoint.save(tensors, sgd, counters); };

  KpnLossOptions lopt = o.loss;
  lopt.keypoints = cfg.keypoints;
  KpnLoss loss(lopt);

  ProgressBar bar("train-kpn", schedule.iterations, counters.iteration,
                  root && o.progress ? stderr : nullptr);
  JsonlLog log(root ? log_path : std::string(), o.resume);
  if (root && (o.progress || comm.size() > 1))
    std::fprintf(stderr, "%s; %s\n", batch_report("train-kpn", plan, o.lr).c_str(),
                 comm.description().c_str());
  const auto start = std::chrono::steady_clock::now();
  KpnTrainResult result;
  result.classes = cfg.classes;

  data::Batch batch;
  nn::Tensor micro_images;  // (m, 3, S, S): one micro-batch of the rank's batch
  GradientAccumulator accumulator;
  std::vector<std::vector<KpnInstance>> instances;
  BudgetFitter budget(o.max_seconds, start, peeked.plan, counters.iteration);
  budget.start_steps(start);
  // Ends the run after the step just taken: checkpoint, weights, result.
  auto finish_run = [&](bool finished) {
    bar.finish();
    save_checkpoint();
    if (root) nn::models::save_network(weights, net);
    result.iterations = counters.iteration;
    result.weights_path = weights;
    result.finished = finished;
    return result;
  };
  while (counters.epoch < epochs && counters.iteration < schedule.iterations) {
    sgd.set_epoch(counters.epoch);
    loader.start_epoch(static_cast<int>(counters.epoch), static_cast<int>(counters.batch));
    auto step_start = std::chrono::steady_clock::now();
    while (loader.next(batch)) {
      // Stage 1 (keypoints + class) until the plan's switch, then every term (eq. 4).
      const int stage =
          schedule.stage2_iteration >= 0 && counters.iteration >= schedule.stage2_iteration ? 2 : 1;
      counters.stage = stage;
      loss.set_stage(stage);
      // The rank's batch in micro-batches of m images (a final one may be smaller); each
      // one's gradient lands in grad, summed over micro-batches by the accumulator.
      const int64_t n_images = batch.size();
      const int64_t micro_count = (n_images + plan.micro - 1) / plan.micro;
      KpnLossTerms terms;
      for (int64_t mb = 0; mb < micro_count; ++mb) {
        const int64_t first = mb * plan.micro, count = std::min(plan.micro, n_images - first);
        const nn::Tensor* images = &batch.images;
        if (micro_count > 1) {
          const int64_t floats = batch.images.numel() / n_images;
          micro_images.resize(
              nn::Shape{count, batch.images.c(), batch.images.h(), batch.images.w()});
          std::copy_n(batch.images.data() + first * floats, count * floats, micro_images.data());
          images = &micro_images;
        }
        instances.assign(static_cast<size_t>(count), {});
        for (int64_t n = 0; n < count; ++n)
          for (const auto& t : batch.targets[static_cast<size_t>(first + n)])
            instances[static_cast<size_t>(n)].push_back({t.keypoints, t.class_index});
        const auto outputs = net.forward(*images);
        const KpnLossTerms t = loss.compute(outputs, instances, o.input_size);
        terms.total += t.total;
        terms.keypoints += t.keypoints;
        terms.obj += t.obj;
        terms.noobj += t.noobj;
        terms.id += t.id;
        terms.responsible += t.responsible;
        nn::zero_grad(tensors);
        net.backward(loss.gradients()[0], loss.gradients()[1], loss.gradients()[2]);
        if (micro_count > 1) accumulator.add(tensors);
      }
      if (micro_count > 1) accumulator.finish(tensors);
      // The mean loss over every micro-batch of every rank: all ranks see the same value,
      // so a non-finite loss anywhere stops all of them at the same step.
      std::vector<double> mean = {terms.total, terms.keypoints, terms.obj, terms.noobj, terms.id};
      for (double& v : mean) v /= static_cast<double>(micro_count);
      comm.average(mean);
      terms.total = mean[0], terms.keypoints = mean[1], terms.obj = mean[2];
      terms.noobj = mean[3], terms.id = mean[4];
      const int64_t it = counters.iteration + 1;
      if (!std::isfinite(terms.total))
        throw TrainingDiverged(
            "non-finite KPN loss at iteration " + std::to_string(it) + " (epoch " +
            std::to_string(counters.epoch) + "): keypoints " + std::to_string(terms.keypoints) +
            ", obj " + std::to_string(terms.obj) + ", noobj " + std::to_string(terms.noobj) +
            ", id " + std::to_string(terms.id) + ". Last good checkpoint: " + ckpt);
      // g = mean over micro-batches and ranks (a NaN anywhere reaches every rank).
      comm.average_gradients(tensors, static_cast<int>(micro_count));
      check_gradients_finite(tensors, it, ckpt);
      if (o.gradient_hook) o.gradient_hook(tensors);
      sgd.step();
      ++counters.iteration;
      ++counters.batch;
      result.losses.push_back(terms);

      const auto now = std::chrono::steady_clock::now();
      const double step_s = std::chrono::duration<double>(now - step_start).count();
      step_start = now;
      result.step_seconds.push_back(step_s);
      const Terms shown = terms_of(terms, stage);
      const int64_t global_images = batch.size() * comm.size();
      bar.update(counters.iteration, global_images, shown);
      if (counters.iteration % o.log_every == 0) {
        Terms logged = shown;
        logged.push_back({"lr", sgd.lr()});
        logged.push_back({"images_per_s", step_s > 0 ? global_images / step_s : 0});
        if (comm.size() > 1) {
          logged.push_back({"step_s", step_s});
          logged.push_back({"allreduce_s", comm.last_reduce().seconds});
        }
        log.write(counters.iteration, counters.epoch, logged, {{"stage", std::to_string(stage)}});
      }
      if (o.max_iterations >= 0 && counters.iteration >= o.max_iterations) {
        // As if killed here: nothing more is written.
        bar.finish();
        result.iterations = counters.iteration;
        return result;
      }
      // The budget (pipeline/schedule_plan.h): the warm-up fixes the plan, refits follow
      // the machine's speed; a changed lr step goes to the optimiser.
      const SchedulePlan before = schedule;
      const BudgetFitter::Fit fit =
          budget.after_step(counters.iteration, now, full, schedule,
                            [&](std::vector<double>& m) { comm.average(m); });
      if (fit != BudgetFitter::Fit::kNone) {
        counters.plan = schedule;
        if (schedule.lr_steps != before.lr_steps) {
          nn::StepSchedule fitted = so.schedule;
          fitted.milestones = schedule.lr_steps;
          sgd.set_schedule(fitted);
        }
        bar.set_total(schedule.iterations);
        const std::string what =
            (schedule.scaled ? "shortened to " : "the epoch schedule fits: ") +
            schedule.describe() +
            (schedule.scaled ? " (epoch schedule: " + full.describe() + ")" : std::string());
        if (root && fit == BudgetFitter::Fit::kFirst)
          std::fprintf(stderr, "\ntrain-kpn: budget %.0f s at %.2f it/s: %s\n", o.max_seconds,
                       budget.rate(), what.c_str());
        log.write(counters.iteration, counters.epoch, {{"rate_it_per_s", budget.rate()}},
                  {{"plan", what}});
      }
      if (schedule.scaled && counters.iteration >= schedule.iterations) {
        if (root && schedule.scaled)
          std::fprintf(stderr, "\ntrain-kpn: the budget's schedule finished at iteration %lld\n",
                       static_cast<long long>(counters.iteration));
        return finish_run(true);
      }
      if (counters.iteration % o.checkpoint_every == 0) save_checkpoint();
      if (budget.active() && any_rank(comm, budget.spent(now))) {
        // The plan had a margin; only a machine that slowed down after the warm-up (or a
        // run shorter than the warm-up) gets here, with its schedule unfinished.
        if (root)
          std::fprintf(stderr, "\n%s\n",
                       budget.stop_message("train-kpn", counters.iteration, schedule).c_str());
        return finish_run(false);
      }
    }
    // Epoch finished: the checkpoint points at the start of the next one.
    ++counters.epoch;
    counters.batch = 0;
    save_checkpoint();
  }
  return finish_run(true);
}

double bare_kpn_step_seconds(const nn::models::KpnConfig& config, int64_t batch, int steps) {
  if (batch < 1 || steps < 1)
    throw std::invalid_argument("bare_kpn_step_seconds: batch and steps must be >= 1");
  nn::models::KeypointProposalNet net(config);
  net.init(1);
  net.set_training(true);
  net.set_input_gradient(false);
  std::vector<nn::NamedTensor> tensors = net.collect();
  nn::Sgd sgd(tensors, nn::SgdOptions{});
  data::Rng rng(7);
  nn::Tensor x(nn::Shape{batch, 3, config.input_size, config.input_size});
  for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(rng.uniform(0, 1));
  std::array<nn::Tensor, 3> r;
  std::vector<double> seconds;
  for (int s = 0; s < steps + 2; ++s) {
    const auto t0 = std::chrono::steady_clock::now();
    nn::zero_grad(tensors);
    const auto out = net.forward(x);
    if (s == 0)
      for (int k = 0; k < 3; ++k) {
        r[static_cast<size_t>(k)] = nn::Tensor(out[static_cast<size_t>(k)]->shape());
        nn::Tensor& g = r[static_cast<size_t>(k)];
        for (int64_t i = 0; i < g.numel(); ++i) g[i] = static_cast<float>(rng.uniform(-1e-3, 1e-3));
      }
    net.backward(r[0], r[1], r[2]);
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
