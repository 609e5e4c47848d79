#include "pipeline/train_cull.h"

#include <chrono>
#include <cmath>
#include <filesystem>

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

}  // namespace

CullTrainResult train_cull(const CullTrainOptions& o) {
  if (o.dataset.empty() || o.kpn_weights.empty() || o.out_dir.empty())
    throw std::invalid_argument("train-cull: dataset, KPN weights and output folder are required");
  if (o.k < 1 || o.batch_size < 1 || o.epochs < 1 || o.checkpoint_every < 1 || o.log_every < 1)
    throw std::invalid_argument("train-cull: k, batch size, epochs and intervals must be >= 1");
  Communicator single_process(Communicator::Launch::kSingleProcess);
  Communicator& comm = o.comm != nullptr ? *o.comm : single_process;
  const BatchPlan plan = make_batch_plan(o.batch_size, comm.size(), o.micro_batch);
  const bool root = comm.is_root();
  const std::string ckpt = (fs::path(o.out_dir) / "cullnet_checkpoint.cnt").string();
  const std::string weights = (fs::path(o.out_dir) / "cullnet.cnt").string();
  const std::string log_path = (fs::path(o.out_dir) / "cullnet_log.jsonl").string();

  const data::Dataset ds = data::read_bop(o.dataset, o.split);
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

  nn::models::CullNetConfig cfg;
  cfg.input_size = o.patch_size;
  cfg.width = o.width;
  cfg.validate();
  nn::models::CullNetResNet net(cfg);
  net.init(o.seed);
  net.set_training(true);
  net.set_input_gradient(false);  // only the parameters learn
  std::vector<nn::NamedTensor> tensors = net.collect();
  nn::SgdOptions so;
  so.momentum = o.momentum;
  so.weight_decay = o.weight_decay;
  so.schedule.lr0 = o.lr;
  so.schedule.milestones = {o.lr_step};
  nn::Sgd sgd(tensors, so);

  // Resumed (or checked) before the KPN pass over the images, so a bad checkpoint fails fast.
  const Checkpointer checkpoint(ckpt, root ? log_path : std::string(),
                                {"cullnet", o.seed, plan.global, net.metadata()}, root);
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

  // Patches per epoch: each image gives its proposals and as many perturbed copies.
  int64_t per_epoch_patches = 0;
  for (const auto& ti : images) per_epoch_patches += 2 * static_cast<int64_t>(ti.proposals.size());
  const int64_t per_epoch = comm.size() > 1 ? plan.batches_per_epoch(per_epoch_patches)
                                            : (per_epoch_patches + o.batch_size - 1) / o.batch_size;
  if (per_epoch == 0)
    throw std::invalid_argument("train-cull: " + std::to_string(per_epoch_patches) +
                                " patches per epoch are fewer than the global batch " +
                                std::to_string(plan.global) + " of " + std::to_string(comm.size()) +
                                " ranks");
  ProgressBar bar("train-cull", o.epochs * per_epoch, counters.iteration,
                  root && o.progress ? stderr : nullptr);
  JsonlLog log(root ? log_path : std::string(), o.resume);
  if (root && (o.progress || comm.size() > 1))
    std::fprintf(stderr, "%s; %s\n", batch_report("train-cull", plan, o.lr, false).c_str(),
                 comm.description().c_str());
  const auto start = std::chrono::steady_clock::now();
  CullTrainResult result;
  result.images = static_cast<int>(images.size());
  result.truth_fallback_images = fallback_images;
  if (fallback_images > 0 && o.progress && root)
    std::fprintf(stderr,
                 "train-cull: %d of %zu images had no valid KPN pose; used poses around "
                 "the ground truth\n",
                 fallback_images, images.size());

  const int64_t S = o.patch_size, patch_floats = 4 * S * S;
  nn::Tensor batch, target, dlogits;
  GradientAccumulator accumulator;
  std::vector<PoseHypothesis> hyps;
  while (counters.epoch < o.epochs) {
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
    auto run_batch = [&](int64_t n) -> bool {  // false: stop now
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
      sgd.step();
      ++counters.iteration;
      ++counters.batch;
      result.losses.push_back(loss);
      const Terms shown = {{"loss", loss}, {"lr", sgd.lr()}};
      bar.update(counters.iteration, n, shown);
      if (counters.iteration % o.log_every == 0)
        log.write(counters.iteration, counters.epoch, shown);
      if (o.max_iterations >= 0 && counters.iteration >= o.max_iterations) return false;
      if (counters.iteration % o.checkpoint_every == 0) save_checkpoint();
      if (o.max_seconds >= 0 &&
          any_rank(comm, std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
                                 .count() >= o.max_seconds)) {
        save_checkpoint();
        if (root) nn::models::save_network(weights, net);
        result.weights_path = weights;
        if (root)
          std::fprintf(stderr, "\ntrain-cull: time budget of %.0f s reached at iteration %lld\n",
                       o.max_seconds, static_cast<long long>(counters.iteration));
        return false;
      }
      return true;
    };

    for (int idx : order) {
      const TrainImage& ti = images[static_cast<size_t>(idx)];
      const int64_t count = 2 * static_cast<int64_t>(ti.proposals.size());
      if (skip >= count) {
        skip -= count;
        continue;
      }
      const data::Sample& sample = ds.samples[static_cast<size_t>(ti.sample)];
      data::Rng rng(data::mix_seed(o.seed, static_cast<uint64_t>(counters.epoch),
                                   static_cast<uint64_t>(ti.sample) + 1));
      hyps.clear();
      for (const auto& p : ti.proposals) {
        PoseHypothesis h;
        h.valid = true;
        h.pose = p;
        hyps.push_back(h);
      }
      for (const auto& p : ti.proposals) {
        PoseHypothesis h;
        h.valid = true;
        h.pose = perturb(p, o.rotation_noise_deg * M_PI / 180, o.translation_noise, rng);
        hyps.push_back(h);
      }
      const render::Image img = render::load_image(sample.image_path);
      const nn::Tensor& patches = estimator.make_patches(img, sample.K, hyps);
      for (int64_t i = skip; i < count; ++i) {
        std::copy(patches.data() + i * patch_floats, patches.data() + (i + 1) * patch_floats,
                  batch.data() + fill * patch_floats);
        // Eq. 2-3: the target is the calibrated confidence of the pose.
        target[fill] = static_cast<float>(pose::calibrated_confidence(
            sample.K, vertices, hyps[static_cast<size_t>(i)].pose, ti.truth));
        if (++fill == o.batch_size) {
          fill = 0;
          if (!run_batch(o.batch_size)) {
            bar.finish();
            result.iterations = counters.iteration;
            return result;
          }
        }
      }
      skip = 0;
    }
    if (fill > 0 && !run_batch(fill)) {
      bar.finish();
      result.iterations = counters.iteration;
      return result;
    }
    ++counters.epoch;
    counters.batch = 0;
    save_checkpoint();
  }
  bar.finish();
  if (root) nn::models::save_network(weights, net);
  result.iterations = counters.iteration;
  result.weights_path = weights;
  result.finished = true;
  return result;
}

}  // namespace cullnet::pipeline
