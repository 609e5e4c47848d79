#include "data/loader.h"

#include <algorithm>
#include <stdexcept>

#include "render/image.h"

namespace cullnet::data {
namespace {

render::Image load_checked(const std::string& path, int width, int height, bool grayscale) {
  render::Image im = render::load_image(path, grayscale);  // throws naming the file
  if (width > 0 && (im.width != width || im.height != height))
    throw DataError(path + ": image is " + std::to_string(im.width) + "x" +
                    std::to_string(im.height) + ", expected " + std::to_string(width) + "x" +
                    std::to_string(height));
  return im;
}

}  // namespace

Loader::Loader(const Dataset& dataset, const LoaderOptions& options)
    : dataset_(dataset), opt_(options), backgrounds_(options.backgrounds) {
  if (opt_.width <= 0 || opt_.height <= 0 || opt_.batch_size <= 0 || opt_.workers < 0 ||
      opt_.prefetch <= 0)
    throw std::invalid_argument(
        "Loader: width, height, batch_size and prefetch must be > 0 and "
        "workers >= 0");
  if (dataset_.samples.empty()) throw std::invalid_argument("Loader: the dataset has no samples");
  const AugmentOptions& ao = opt_.augment_options;
  if (!(ao.occlusion_probability >= 0 && ao.occlusion_probability <= 1) ||
      !(ao.occlusion_min >= 0 && ao.occlusion_min <= ao.occlusion_max) || ao.occluders_max < 1)
    throw std::invalid_argument(
        "Loader: occlusion probability must be in [0, 1], 0 <= occlusion_min <= occlusion_max "
        "and occluders_max >= 1");
  if (opt_.shard_count < 1 || opt_.shard_index < 0 || opt_.shard_index >= opt_.shard_count)
    throw std::invalid_argument("Loader: shard " + std::to_string(opt_.shard_index) + " of " +
                                std::to_string(opt_.shard_count) + " does not exist");
  if (!(opt_.min_visib_fract >= 0 && opt_.min_visib_fract <= 1))
    throw std::invalid_argument("Loader: min_visib_fract must be in [0, 1]");
  class_ids_ = data::class_ids(dataset_);
  for (size_t k = 0; k < class_ids_.size(); ++k) class_index_[class_ids_[k]] = static_cast<int>(k);
  ring_.resize(opt_.prefetch);
  cache_.resize(dataset_.samples.size());
  // The photographs are decoded up front (data/background.h, preload).
  if (opt_.augment && backgrounds_.num_files() > 0) backgrounds_.preload(std::max(1, opt_.workers));
  start_epoch(0);
}

Loader::~Loader() {
  stop();
}

std::vector<int> Loader::order_for(int epoch) const {
  if (opt_.shuffle) {
    Rng rng(mix_seed(opt_.seed, 0x5348554646ULL, static_cast<uint64_t>(epoch)));
    return random_permutation(static_cast<int>(dataset_.samples.size()), rng);
  }
  std::vector<int> order(dataset_.samples.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
  return order;
}

int Loader::batches_per_epoch() const {
  const int n = static_cast<int>(dataset_.samples.size());
  if (opt_.shard_count > 1) return n / (opt_.batch_size * opt_.shard_count);
  return opt_.drop_last ? n / opt_.batch_size : (n + opt_.batch_size - 1) / opt_.batch_size;
}

int Loader::global_position(int k) const {
  const int b = k / opt_.batch_size;
  return (b * opt_.shard_count + opt_.shard_index) * opt_.batch_size + k % opt_.batch_size;
}

int Loader::batch_count(int b) const {
  return std::min(opt_.batch_size, num_positions_ - b * opt_.batch_size);
}

void Loader::prepare(Batch& batch, int b) const {
  const int n = batch_count(b);
  batch.epoch = epoch_;
  batch.index = b;
  batch.images.resize(nn::Shape{n, 3, opt_.height, opt_.width});
  batch.masks.resize(nn::Shape{n, 1, opt_.height, opt_.width});
  batch.K.assign(n, pose::Intrinsics{});
  batch.targets.assign(n, {});
  batch.samples.assign(n, -1);
}

void Loader::load_into(int sample, uint64_t seed, int n, Batch& batch) const {
  const Sample& s = dataset_.samples[sample];
  const std::shared_ptr<const Decoded> d = decoded(sample);
  const render::Image& image = d->image;
  const render::Image& mask = d->mask;

  Rng rng(seed);
  AugmentParams p;  // identity unless augmenting
  if (opt_.augment) p = sample_augment(image.width, image.height, opt_.augment_options, rng);
  const AugmentOptions& ao = opt_.augment_options;
  if (opt_.augment && ao.zoom_view_probability > 0 && !s.instances.empty() &&
      rng.coin(ao.zoom_view_probability)) {
    // A zoom view around one of the image's instances (data/augment.h, zoom_view()).
    const size_t pick =
        std::min(s.instances.size() - 1, static_cast<size_t>(rng.uniform() * s.instances.size()));
    const Instance& inst = s.instances[pick];
    auto it = dataset_.objects.find(inst.obj_id);
    if (it != dataset_.objects.end()) {
      const Eigen::Matrix2Xd kp = pose::project(s.K, inst.pose, bbox_keypoints(it->second));
      if (kp.allFinite())
        zoom_view(image.width, image.height, kp.rowwise().minCoeff(), kp.rowwise().maxCoeff(), ao,
                  rng, p);
    }
  }
  thread_local render::Image out, out_mask;  // reused per worker thread
  const ImageTransform T = augment(image, mask, opt_.width, opt_.height, p, opt_.augment_options,
                                   &backgrounds_, rng, out, out_mask);
  const pose::Intrinsics K = T.apply(s.K);

  // (3, H, W) floats of image n: byte / 255.
  const size_t plane = static_cast<size_t>(opt_.width) * opt_.height;
  float* dst = batch.images.data() + static_cast<size_t>(n) * 3 * plane;
  for (size_t i = 0; i < plane; ++i)
    for (int c = 0; c < 3; ++c) dst[c * plane + i] = out.data[i * 3 + c] * (1.0f / 255.0f);
  float* dm = batch.masks.data() + static_cast<size_t>(n) * plane;
  if (out_mask.empty())
    std::fill(dm, dm + plane, 0.0f);
  else
    for (size_t i = 0; i < plane; ++i) dm[i] = out_mask.data[i] ? 1.0f : 0.0f;

  batch.K[n] = K;
  batch.samples[n] = sample;
  std::vector<ObjectTarget>& targets = batch.targets[n];
  targets.clear();
  for (const Instance& inst : s.instances) {
    auto it = dataset_.objects.find(inst.obj_id);
    if (it == dataset_.objects.end())
      throw DataError(s.id + ": object " + std::to_string(inst.obj_id) + " has no model info");
    if (inst.visib_fract < opt_.min_visib_fract) continue;
    ObjectTarget t;
    t.obj_id = inst.obj_id;
    t.class_index = class_index_.at(inst.obj_id);
    t.symmetric = it->second.symmetric;
    t.visib_fract = inst.visib_fract;
    t.pose = inst.pose;
    t.keypoints = pose::project(K, inst.pose, bbox_keypoints(it->second));
    targets.push_back(std::move(t));
  }
}

std::shared_ptr<const Loader::Decoded> Loader::decoded(int sample) const {
  {
    std::lock_guard<std::mutex> lock(cache_mu_);
    if (cache_[static_cast<size_t>(sample)]) return cache_[static_cast<size_t>(sample)];
  }
  const Sample& s = dataset_.samples[sample];
  auto d = std::make_shared<Decoded>();
  d->image = load_checked(s.image_path, s.width, s.height, false);
  // Union of the instances' masks (visible part by default).
  for (const Instance& inst : s.instances) {
    const std::string& path =
        opt_.visible_mask && !inst.mask_visib_path.empty() ? inst.mask_visib_path : inst.mask_path;
    if (path.empty()) continue;
    const render::Image m = load_checked(path, d->image.width, d->image.height, true);
    if (d->mask.empty()) d->mask = render::Image(d->image.width, d->image.height, 1);
    for (size_t i = 0; i < m.data.size(); ++i)
      if (m.data[i]) d->mask.data[i] = 255;
  }
  const size_t bytes = d->image.data.size() + d->mask.data.size();
  std::lock_guard<std::mutex> lock(cache_mu_);
  auto& slot = cache_[static_cast<size_t>(sample)];
  if (!slot && cached_bytes_ + bytes <= opt_.cache_bytes) {
    slot = d;
    cached_bytes_ += bytes;
  }
  return d;
}

void Loader::stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stopping_ = true;
  }
  cv_work_.notify_all();
  cv_done_.notify_all();
  for (std::thread& t : threads_) t.join();
  threads_.clear();
  stopping_ = false;
}

void Loader::start_epoch(int epoch, int first_batch) {
  stop();
  if (first_batch < 0 || first_batch > batches_per_epoch())
    throw std::invalid_argument("Loader::start_epoch: first_batch out of range");
  epoch_ = epoch;
  order_ = order_for(epoch);
  num_positions_ = opt_.drop_last || opt_.shard_count > 1 ? batches_per_epoch() * opt_.batch_size
                                                          : static_cast<int>(order_.size());
  next_batch_ = first_batch;
  next_position_ = first_batch * opt_.batch_size;
  for (Slot& s : ring_) {
    s.batch_index = -1;
    s.done = 0;
    s.error = nullptr;
  }
  for (int i = 0; i < opt_.workers; ++i) threads_.emplace_back([this] { worker(); });
}

void Loader::worker() {
  std::unique_lock<std::mutex> lock(mu_);
  const int P = static_cast<int>(ring_.size());
  for (;;) {
    // Claim the next position once its batch fits in the ring.
    cv_work_.wait(lock, [&] {
      return stopping_ || next_position_ >= num_positions_ ||
             next_position_ / opt_.batch_size < next_batch_ + P;
    });
    if (stopping_ || next_position_ >= num_positions_) return;
    const int k = next_position_++;
    const int b = k / opt_.batch_size, n = k % opt_.batch_size;
    Slot& slot = ring_[b % P];
    if (slot.batch_index != b) {  // first image of batch b: claims are in order
      prepare(slot.batch, b);
      slot.batch_index = b;
      slot.done = 0;
      slot.error = nullptr;
    }
    const int sample = order_[global_position(k)];
    const uint64_t seed = mix_seed(opt_.seed, static_cast<uint64_t>(epoch_),
                                   static_cast<uint64_t>(global_position(k)));
    lock.unlock();
    std::exception_ptr error;
    try {
      load_into(sample, seed, n, slot.batch);
    } catch (...) {
      error = std::current_exception();
    }
    lock.lock();
    if (error && !slot.error) slot.error = error;
    if (++slot.done == batch_count(b)) cv_done_.notify_all();
  }
}

bool Loader::next(Batch& out) {
  const int b = next_batch_;
  if (b * opt_.batch_size >= num_positions_) return false;
  const int P = static_cast<int>(ring_.size());
  Slot& slot = ring_[b % P];
  if (opt_.workers == 0) {
    prepare(slot.batch, b);
    for (int n = 0; n < batch_count(b); ++n) {
      const int k = global_position(b * opt_.batch_size + n);
      load_into(order_[k],
                mix_seed(opt_.seed, static_cast<uint64_t>(epoch_), static_cast<uint64_t>(k)), n,
                slot.batch);
    }
    std::swap(out, slot.batch);
    ++next_batch_;
    return true;
  }
  std::unique_lock<std::mutex> lock(mu_);
  cv_done_.wait(lock, [&] { return slot.batch_index == b && slot.done == batch_count(b); });
  std::exception_ptr error = slot.error;
  std::swap(out, slot.batch);
  slot.batch_index = -1;
  slot.error = nullptr;
  ++next_batch_;
  lock.unlock();
  cv_work_.notify_all();
  if (error) std::rethrow_exception(error);
  return true;
}

}  // namespace cullnet::data
