#include "pipeline/replicas.h"

#include <omp.h>

#include <algorithm>
#include <exception>
#include <stdexcept>
#include <string>

namespace cullnet::pipeline {

Replicas::Replicas(std::vector<std::vector<nn::NamedTensor>> tensors)
    : tensors_(std::move(tensors)) {
  if (tensors_.empty()) throw std::invalid_argument("Replicas: no replica given");
  const auto& first = tensors_[0];
  for (size_t r = 1; r < tensors_.size(); ++r) {
    const auto& other = tensors_[r];
    const std::string who = "Replicas: replica " + std::to_string(r);
    if (other.size() != first.size())
      throw std::invalid_argument(who + " has " + std::to_string(other.size()) +
                                  " tensors, replica 0 has " + std::to_string(first.size()));
    for (size_t k = 0; k < first.size(); ++k) {
      const auto &a = first[k], &b = other[k];
      if (a.name != b.name || (a.param == nullptr) != (b.param == nullptr) ||
          a.value->shape() != b.value->shape())
        throw std::invalid_argument(who + "'s tensor " + std::to_string(k) + " is '" + b.name +
                                    "' " + b.value->shape().str() + ", replica 0's is '" + a.name +
                                    "' " + a.value->shape().str());
    }
  }
}

void Replicas::copy_values_from_first(int replica) {
  const auto& from = tensors_[0];
  auto& to = tensors_[static_cast<size_t>(replica)];
  for (size_t k = 0; k < from.size(); ++k)
    std::copy_n(from[k].value->data(), from[k].value->numel(), to[k].value->data());
}

void Replicas::average_buffers(int replicas) {
  if (replicas < 2) return;
  const float inv = 1.0f / static_cast<float>(replicas);
  auto& first = tensors_[0];
  for (size_t k = 0; k < first.size(); ++k) {
    if (first[k].param != nullptr) continue;
    nn::Tensor& v = *first[k].value;
    for (int64_t i = 0; i < v.numel(); ++i) {
      float sum = v[i];
      for (int r = 1; r < replicas; ++r) sum += (*tensors_[static_cast<size_t>(r)][k].value)[i];
      v[i] = sum * inv;
    }
  }
}

void Replicas::run_serial(int64_t micro_count, const std::function<void(int, int64_t)>& step) {
  auto& first = tensors_[0];
  for (int64_t j = 0; j < micro_count; ++j) {
    nn::zero_grad(first);
    step(0, j);
    if (micro_count > 1) serial_.add(first);
  }
  if (micro_count > 1) serial_.finish(first);
}

void Replicas::accumulate(int64_t round, int64_t rounds, int64_t micro_count, int t, int threads) {
  auto& first = tensors_[0];
  const int64_t j0 = round * threads;
  const int in_round = static_cast<int>(std::min<int64_t>(threads, micro_count - j0));
  size_t k = 0;
  for (size_t p = 0; p < first.size(); ++p) {
    if (first[p].param == nullptr) continue;
    nn::Tensor& g0 = first[p].param->grad;
    const int64_t n = g0.numel();
    // Thread t's share, in 16-float (64-byte) steps.
    const int64_t chunk = ((n + threads - 1) / threads + 15) / 16 * 16;
    const int64_t begin = std::min(n, t * chunk), end = std::min(n, begin + chunk);
    float* out = rounds > 1 ? acc_[k].data() : g0.data();
    for (int64_t i = begin; i < end; ++i) {
      // The order of j: acc (the earlier rounds' sum), then this round's replicas.
      float sum = round == 0 ? g0[i] : out[i] + g0[i];
      for (int r = 1; r < in_round; ++r) sum += tensors_[static_cast<size_t>(r)][p].param->grad[i];
      out[i] = sum;
      if (rounds > 1 && round == rounds - 1) g0[i] = sum;
    }
    ++k;
  }
}

void Replicas::run(int64_t micro_count, const std::function<void(int, int64_t)>& step) {
  if (micro_count < 1)
    throw std::invalid_argument("Replicas::run: micro_count " + std::to_string(micro_count) +
                                " must be >= 1");
  const int wanted = static_cast<int>(std::min<int64_t>(count(), micro_count));
  if (wanted < 2 || omp_in_parallel()) {
    last_threads_ = 1;
    run_serial(micro_count, step);
    return;
  }
  // acc_: one tensor per parameter, used when the team needs more than one round.
  size_t params = 0;
  for (const auto& e : tensors_[0])
    if (e.param != nullptr) {
      if (params == acc_.size()) acc_.emplace_back();
      acc_[params++].resize(e.param->grad.shape());
    }
  std::vector<std::exception_ptr> errors(static_cast<size_t>(wanted));
  int threads_seen = 1;
#pragma omp parallel num_threads(wanted)
  {
    const int t = omp_get_thread_num(), threads = omp_get_num_threads();
    if (t == 0) threads_seen = threads;
    omp_set_num_threads(1);  // this thread's layers run on it alone
    // Replica 0's values before any forward changes its buffers (BatchNorm's running
    // statistics), hence the barrier.
    if (t > 0) copy_values_from_first(t);
#pragma omp barrier
    const int64_t rounds = (micro_count + threads - 1) / threads;
    for (int64_t round = 0; round < rounds; ++round) {
      const int64_t j = round * threads + t;
      if (j < micro_count) {
        try {
          nn::zero_grad(tensors_[static_cast<size_t>(t)]);
          step(t, j);
        } catch (...) {
          errors[static_cast<size_t>(t)] = std::current_exception();
        }
      }
#pragma omp barrier
      bool failed = false;
      for (const auto& e : errors) failed = failed || static_cast<bool>(e);
      if (failed) break;  // every thread reads the same errors here
      accumulate(round, rounds, micro_count, t, threads);
#pragma omp barrier
    }
  }
  last_threads_ = threads_seen;
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
  average_buffers(static_cast<int>(std::min<int64_t>(threads_seen, micro_count)));
}

int replica_count(int requested, int64_t micro_count, const char* tool) {
  if (requested < 0)
    throw std::invalid_argument(std::string(tool) + ": replicas must be >= 0 (0: automatic), got " +
                                std::to_string(requested));
  const int64_t want = requested == 0 ? omp_get_max_threads() : requested;
  return static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(want, micro_count)));
}

}  // namespace cullnet::pipeline
