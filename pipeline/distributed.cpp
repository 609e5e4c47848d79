#include "pipeline/distributed.h"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <sstream>
#include <thread>

#ifdef CULLNET_HAVE_MPI
// The C API only: MPI's deprecated C++ bindings are not needed (and not warning-clean).
#define OMPI_SKIP_MPICXX 1
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif

namespace cullnet::pipeline {
namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// One line per tensor: what every rank must agree on before a broadcast.
std::vector<std::string> signature(const std::vector<nn::NamedTensor>& tensors) {
  std::vector<std::string> lines;
  lines.reserve(tensors.size());
  for (const auto& t : tensors)
    lines.push_back(t.name + " " + t.value->shape().str() + (t.param ? " parameter" : " buffer"));
  return lines;
}

std::string join_lines(const std::vector<std::string>& lines) {
  std::string s;
  for (const auto& l : lines) s += l + "\n";
  return s;
}

std::vector<std::string> split_lines(const std::string& s) {
  std::vector<std::string> lines;
  std::istringstream in(s);
  std::string l;
  while (std::getline(in, l)) lines.push_back(l);
  return lines;
}

// "" when equal, else the first difference of `mine` against rank 0's `root`.
std::string first_difference(const std::vector<std::string>& root,
                             const std::vector<std::string>& mine) {
  const size_t n = std::min(root.size(), mine.size());
  for (size_t i = 0; i < n; ++i)
    if (root[i] != mine[i])
      return "tensor " + std::to_string(i) + " is '" + mine[i] + "' here but '" + root[i] +
             "' on rank 0";
  if (root.size() != mine.size())
    return std::to_string(mine.size()) + " tensors here but " + std::to_string(root.size()) +
           " on rank 0";
  return "";
}

void validate(const CommunicatorOptions& o) {
  if (!(o.bucket_bytes >= 4 && o.bucket_bytes <= (int64_t{1} << 30)))
    throw std::invalid_argument("Communicator: bucket_bytes " + std::to_string(o.bucket_bytes) +
                                " outside [4, 1 GiB]");
}

bool env_set(const char* name) {
  const char* v = std::getenv(name);
  return v != nullptr && *v != '\0';
}

}  // namespace

bool mpi_compiled_in() {
#ifdef CULLNET_HAVE_MPI
  return true;
#else
  return false;
#endif
}

bool launched_by_mpi() {
  return env_set("OMPI_COMM_WORLD_SIZE") || env_set("PMIX_RANK") || env_set("PMI_RANK");
}

float mean_scale(int64_t n) {
  if (n < 1) throw std::invalid_argument("mean_scale: n = " + std::to_string(n) + " < 1");
  return static_cast<float>(1.0 / static_cast<double>(n));
}

// ---------------------------------------------------------------------------------------
// MPI implementation.
#ifdef CULLNET_HAVE_MPI

namespace {
bool g_mpi_communicator_exists = false;  // one MPI communicator per process
}  // namespace

struct Communicator::Mpi {
  MPI_Comm comm = MPI_COMM_WORLD;
  int rank = 0, size = 1;
  double timeout_s = 300;
  bool broken = false;  // a call failed or timed out: no more calls, no finalize
  // Packed gradients / broadcast values, reused. A Tensor for its huge-page backing: the
  // shared-memory transport copies large messages page by page.
  nn::Tensor flat;
  std::vector<MPI_Request> requests;

  // Throws DistributedError naming `call` unless rc is MPI_SUCCESS.
  void check(int rc, const std::string& call) {
    if (rc == MPI_SUCCESS) return;
    broken = true;
    char text[MPI_MAX_ERROR_STRING];
    int len = 0;
    if (MPI_Error_string(rc, text, &len) != MPI_SUCCESS) len = 0;
    throw DistributedError(call + " failed on rank " + std::to_string(rank) + " of " +
                           std::to_string(size) + ": " +
                           (len > 0 ? std::string(text, static_cast<size_t>(len))
                                    : "MPI error code " + std::to_string(rc)));
  }

  void usable(const char* what) const {
    if (broken)
      throw DistributedError(std::string(what) +
                             ": the communicator is unusable after an earlier MPI failure");
  }

  // Waits until at most `keep` of `requests` are outstanding, completing the oldest
  // first (watchdog: polls MPI_Testall until the deadline).
  void wait_all(const std::string& call, size_t keep = 0) {
    if (requests.size() <= keep) return;
    const int n = static_cast<int>(requests.size() - keep);
    if (timeout_s <= 0) {
      check(MPI_Waitall(n, requests.data(), MPI_STATUSES_IGNORE), "MPI_Waitall after " + call);
    } else {
      const auto t0 = Clock::now();
      for (int64_t polls = 0;; ++polls) {
        int done = 0;
        check(MPI_Testall(n, requests.data(), &done, MPI_STATUSES_IGNORE),
              "MPI_Testall after " + call);
        if (done) break;
        if (seconds_since(t0) > timeout_s) {
          broken = true;
          std::ostringstream msg;
          msg << call << " did not complete within " << timeout_s << " s on rank " << rank << " of "
              << size
              << ": another rank died, hangs, or stopped calling the same collectives "
                 "(watchdog timeout, --mpi-timeout)";
          throw DistributedError(msg.str());
        }
        // Spin briefly (fast collectives), then poll gently so that a rank waiting for a
        // slower one leaves the cores to it on an oversubscribed node.
        if (polls > 2000) std::this_thread::sleep_for(std::chrono::microseconds(50));
      }
    }
    requests.erase(requests.begin(), requests.begin() + n);
  }

  static int count_of(int64_t n, const std::string& call) {
    if (n > INT_MAX)
      throw DistributedError(call + ": " + std::to_string(n) + " elements exceed MPI's int count");
    return static_cast<int>(n);
  }

  void bcast(void* data, int64_t count, MPI_Datatype type, const std::string& call) {
    requests.emplace_back();
    check(MPI_Ibcast(data, count_of(count, call), type, 0, comm, &requests.back()), call);
  }
  void allreduce(void* data, int64_t count, MPI_Datatype type, MPI_Op op, const std::string& call) {
    if (timeout_s <= 0) {  // no watchdog: the blocking call (MPI's tuned algorithms)
      check(MPI_Allreduce(MPI_IN_PLACE, data, count_of(count, call), type, op, comm),
            "MPI_Allreduce" + call.substr(call.find(' ')));
      return;
    }
    requests.emplace_back();
    check(
        MPI_Iallreduce(MPI_IN_PLACE, data, count_of(count, call), type, op, comm, &requests.back()),
        call);
  }
};

Communicator::Communicator(Launch launch, const CommunicatorOptions& options) : options_(options) {
  validate(options_);
  if (launch == Launch::kSingleProcess || !launched_by_mpi()) return;
  if (g_mpi_communicator_exists)
    throw DistributedError("Communicator: an MPI communicator already exists in this process");
  int initialized = 0, finalized = 0;
  MPI_Initialized(&initialized);
  MPI_Finalized(&finalized);
  if (initialized || finalized)
    throw DistributedError("Communicator: MPI was already initialised or finalised elsewhere");
  int provided = 0;
  if (MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided) != MPI_SUCCESS)
    throw DistributedError("MPI_Init_thread failed");
  g_mpi_communicator_exists = true;
  impl_ = std::make_unique<Mpi>();
  impl_->timeout_s = options_.timeout_s;
  impl_->check(MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN),
               "MPI_Comm_set_errhandler");
  if (provided < MPI_THREAD_FUNNELED)
    throw DistributedError("MPI_Init_thread: the MPI library lacks MPI_THREAD_FUNNELED");
  impl_->check(MPI_Comm_rank(MPI_COMM_WORLD, &impl_->rank), "MPI_Comm_rank");
  impl_->check(MPI_Comm_size(MPI_COMM_WORLD, &impl_->size), "MPI_Comm_size");
  rank_ = impl_->rank;
  size_ = impl_->size;
}

Communicator::~Communicator() {
  if (!impl_) return;
  // Finalizing waits for every rank; after a failure (or while an exception unwinds,
  // e.g. on one rank only) that would hang, so the process leaves without it and mpirun
  // ends the job.
  if (!impl_->broken && std::uncaught_exceptions() == 0) MPI_Finalize();
}

void Communicator::broadcast(const std::vector<nn::NamedTensor>& tensors) {
  if (!impl_) return;
  Mpi& m = *impl_;
  m.usable("broadcast");
  // 1. Rank 0's signature to everyone; each rank compares it with its own.
  const std::vector<std::string> mine = signature(tensors);
  std::string text = is_root() ? join_lines(mine) : std::string();
  int64_t length = static_cast<int64_t>(text.size());
  m.bcast(&length, 1, MPI_INT64_T, "MPI_Ibcast (tensor list length)");
  m.wait_all("MPI_Ibcast (tensor list length)");
  text.resize(static_cast<size_t>(length));
  m.bcast(text.data(), length, MPI_CHAR, "MPI_Ibcast (tensor list)");
  m.wait_all("MPI_Ibcast (tensor list)");
  const std::string diff = first_difference(split_lines(text), mine);
  // 2. Agree on the outcome, so either every rank goes on or every rank throws.
  const int64_t worst = max(diff.empty() ? 0 : rank_ + 1);
  if (!diff.empty())
    throw DistributedError("broadcast of the weights: rank " + std::to_string(rank_) +
                           " holds other tensors than rank 0: " + diff);
  if (worst > 0)
    throw DistributedError("broadcast of the weights: rank " + std::to_string(worst - 1) +
                           " holds other tensors than rank 0 (see its message)");
  // 3. Values in buckets.
  int64_t total = 0;
  for (const auto& t : tensors) total += t.value->numel();
  m.flat.resize(nn::Shape{total});
  if (is_root()) {
    float* p = m.flat.data();
    for (const auto& t : tensors) p = std::copy_n(t.value->data(), t.value->numel(), p);
  }
  const int64_t bucket = std::max<int64_t>(1, options_.bucket_bytes / 4);
  for (int64_t off = 0; off < total; off += bucket)
    m.bcast(m.flat.data() + off, std::min(bucket, total - off), MPI_FLOAT,
            "MPI_Ibcast (weights, floats " + std::to_string(off) + "..)");
  m.wait_all("MPI_Ibcast (weights, " + std::to_string(total * 4) + " bytes)");
  if (!is_root()) {
    const float* p = m.flat.data();
    for (const auto& t : tensors) {
      std::copy_n(p, t.value->numel(), t.value->data());
      p += t.value->numel();
    }
  }
}

void Communicator::average_gradients(const std::vector<nn::NamedTensor>& tensors, int local_steps) {
  const auto t0 = Clock::now();
  const float scale = mean_scale(static_cast<int64_t>(size_) * local_steps);
  last_reduce_ = ReduceStats{};
  if (impl_) {
    Mpi& m = *impl_;
    m.usable("average_gradients");
    if (options_.bucketed) {
      // Tensors of at least half a bucket are reduced in place, alone; the smaller ones
      // (biases, norms, thin convs) are packed in order into buckets of up to `bucket`
      // floats, one message each. So small tensors do not cost a message each and the
      // large ones are not copied (copying is what a single node pays most for).
      const int64_t bucket = std::max<int64_t>(1, options_.bucket_bytes / 4);
      auto alone = [&](const nn::Tensor& g) { return g.numel() * 2 >= bucket; };
      int64_t packed_total = 0;
      for (const auto& t : tensors)
        if (t.param && !alone(t.param->grad)) packed_total += t.param->grad.numel();
      m.flat.resize(nn::Shape{std::max<int64_t>(packed_total, 1)});
      std::vector<int64_t> offset;  // per parameter: in flat, or -1 (reduced in place)
      int64_t begin = 0, end = 0;   // the bucket being filled: flat[begin, end)
      auto post = [&](float* data, int64_t n) {
        const std::string what = "MPI_Iallreduce (gradient message " +
                                 std::to_string(last_reduce_.messages + 1) + ": " +
                                 std::to_string(n * 4) + " bytes)";
        m.allreduce(data, n, MPI_FLOAT, MPI_SUM, what);
        ++last_reduce_.messages;
        last_reduce_.bytes += n * 4;
        // One message in flight: concurrent reductions compete for the same memory
        // bandwidth (docs/kernels.md, "Allreduce one message in flight").
        m.wait_all(what);
      };
      for (const auto& t : tensors) {
        if (!t.param) continue;
        nn::Tensor& g = t.param->grad;
        if (alone(g)) {
          offset.push_back(-1);
          post(g.data(), g.numel());
          continue;
        }
        if (end + g.numel() - begin > bucket) {  // full: send it, start the next
          post(m.flat.data() + begin, end - begin);
          begin = end;
        }
        offset.push_back(end);
        std::copy_n(g.data(), g.numel(), m.flat.data() + end);
        end += g.numel();
      }
      if (end > begin) post(m.flat.data() + begin, end - begin);
      m.wait_all("MPI_Iallreduce (gradients: " + std::to_string(last_reduce_.bytes) + " bytes in " +
                 std::to_string(last_reduce_.messages) +
                 (last_reduce_.messages == 1 ? " message)" : " messages)"));
      size_t k = 0;
      for (const auto& t : tensors) {
        if (!t.param) continue;
        nn::Tensor& g = t.param->grad;
        const float* src = offset[k] < 0 ? g.data() : m.flat.data() + offset[k];
        ++k;
        for (int64_t i = 0; i < g.numel(); ++i) g[i] = src[i] * scale;
      }
    } else {
      // Reference: one in-place allreduce per parameter tensor.
      for (const auto& t : tensors) {
        if (!t.param) continue;
        nn::Tensor& g = t.param->grad;
        m.allreduce(g.data(), g.numel(), MPI_FLOAT, MPI_SUM,
                    "MPI_Iallreduce (gradient of '" + t.name + "')");
        m.wait_all("MPI_Iallreduce (gradient of '" + t.name + "')");
        ++last_reduce_.messages;
        last_reduce_.bytes += g.numel() * 4;
      }
      for (const auto& t : tensors) {
        if (!t.param) continue;
        nn::Tensor& g = t.param->grad;
        for (int64_t i = 0; i < g.numel(); ++i) g[i] = g[i] * scale;
      }
    }
    last_reduce_.seconds = seconds_since(t0);
    return;
  }
  if (scale != 1.0f)
    for (const auto& t : tensors) {
      if (!t.param) continue;
      nn::Tensor& g = t.param->grad;
      for (int64_t i = 0; i < g.numel(); ++i) g[i] = g[i] * scale;
    }
  last_reduce_.seconds = seconds_since(t0);
}

void Communicator::average(std::vector<double>& values) {
  if (!impl_ || values.empty()) return;
  impl_->usable("average");
  impl_->allreduce(values.data(), static_cast<int64_t>(values.size()), MPI_DOUBLE, MPI_SUM,
                   "MPI_Iallreduce (average of " + std::to_string(values.size()) + " values)");
  impl_->wait_all("MPI_Iallreduce (average of " + std::to_string(values.size()) + " values)");
  for (double& v : values) v /= size_;
}

int64_t Communicator::max(int64_t value) {
  if (!impl_) return value;
  impl_->usable("max");
  impl_->allreduce(&value, 1, MPI_INT64_T, MPI_MAX, "MPI_Iallreduce (max)");
  impl_->wait_all("MPI_Iallreduce (max)");
  return value;
}

void Communicator::barrier() {
  if (!impl_) return;
  impl_->usable("barrier");
  impl_->requests.emplace_back();
  impl_->check(MPI_Ibarrier(impl_->comm, &impl_->requests.back()), "MPI_Ibarrier");
  impl_->wait_all("MPI_Ibarrier");
}

#else  // !CULLNET_HAVE_MPI: a single process; every collective is the identity.

struct Communicator::Mpi {};

Communicator::Communicator(Launch launch, const CommunicatorOptions& options) : options_(options) {
  validate(options_);
  if (launch == Launch::kFromEnvironment && launched_by_mpi())
    std::fprintf(stderr,
                 "cullnet: started by an MPI launcher, but built without MPI: every process "
                 "trains alone\n");
}

Communicator::~Communicator() = default;

void Communicator::broadcast(const std::vector<nn::NamedTensor>&) {}

void Communicator::average_gradients(const std::vector<nn::NamedTensor>& tensors, int local_steps) {
  const auto t0 = Clock::now();
  const float scale = mean_scale(local_steps);
  last_reduce_ = ReduceStats{};
  if (scale != 1.0f)
    for (const auto& t : tensors) {
      if (!t.param) continue;
      nn::Tensor& g = t.param->grad;
      for (int64_t i = 0; i < g.numel(); ++i) g[i] = g[i] * scale;
    }
  last_reduce_.seconds = seconds_since(t0);
}

void Communicator::average(std::vector<double>&) {}
int64_t Communicator::max(int64_t value) {
  return value;
}
void Communicator::barrier() {}

#endif  // CULLNET_HAVE_MPI

void Communicator::set_options(const CommunicatorOptions& options) {
  validate(options);
  options_ = options;
#ifdef CULLNET_HAVE_MPI
  if (impl_) impl_->timeout_s = options.timeout_s;
#endif
}

std::string Communicator::description() const {
  if (!uses_mpi()) return "single process";
  return "MPI, " + std::to_string(size_) + " rank" + (size_ == 1 ? "" : "s") + " (this is rank " +
         std::to_string(rank_) + ")";
}

bool any_rank(Communicator& comm, bool local) {
  return comm.size() == 1 ? local : comm.max(local ? 1 : 0) > 0;
}

// ---------------------------------------------------------------------------------------
// Micro-batch accumulation.

void GradientAccumulator::add(const std::vector<nn::NamedTensor>& tensors) {
  size_t k = 0;
  for (const auto& t : tensors) {
    if (!t.param) continue;
    const nn::Tensor& g = t.param->grad;
    if (k == acc_.size()) acc_.emplace_back();
    nn::Tensor& a = acc_[k++];
    if (count_ == 0) {
      a.resize(g.shape());
      std::copy_n(g.data(), g.numel(), a.data());
    } else {
      nn::require_same_shape(a, g, "GradientAccumulator::add ('" + t.name + "')");
      for (int64_t i = 0; i < g.numel(); ++i) a[i] += g[i];
    }
  }
  if (count_ > 0 && k != acc_.size())
    throw std::logic_error("GradientAccumulator::add: another number of parameters than before");
  acc_.resize(k);
  ++count_;
}

void GradientAccumulator::finish(const std::vector<nn::NamedTensor>& tensors, float scale) {
  if (count_ == 0) throw std::logic_error("GradientAccumulator::finish: nothing was added");
  size_t k = 0;
  for (const auto& t : tensors) {
    if (!t.param) continue;
    if (k == acc_.size())
      throw std::logic_error("GradientAccumulator::finish: more parameters than added");
    nn::Tensor& g = t.param->grad;
    const nn::Tensor& a = acc_[k++];
    nn::require_same_shape(g, a, "GradientAccumulator::finish ('" + t.name + "')");
    if (scale == 1.0f)
      std::copy_n(a.data(), a.numel(), g.data());
    else
      for (int64_t i = 0; i < g.numel(); ++i) g[i] = a[i] * scale;
  }
  count_ = 0;
}

// ---------------------------------------------------------------------------------------
// Batch plans and shards.

BatchPlan make_batch_plan(int64_t global_batch, int ranks, int64_t micro_batch) {
  if (ranks < 1) throw std::invalid_argument("batch plan: " + std::to_string(ranks) + " ranks");
  if (global_batch < 1)
    throw std::invalid_argument("batch plan: global batch " + std::to_string(global_batch) +
                                " must be >= 1");
  if (global_batch % ranks != 0)
    throw std::invalid_argument("batch plan: global batch " + std::to_string(global_batch) +
                                " is not divisible by the " + std::to_string(ranks) +
                                " ranks; choose --batch as a multiple of the rank count");
  BatchPlan p;
  p.global = global_batch;
  p.ranks = ranks;
  p.per_rank = global_batch / ranks;
  p.micro = micro_batch == 0 ? p.per_rank : micro_batch;
  if (p.micro < 1 || p.per_rank % p.micro != 0)
    throw std::invalid_argument(
        "batch plan: micro-batch " + std::to_string(micro_batch) +
        " does not divide the per-rank batch " + std::to_string(p.per_rank) + " (global batch " +
        std::to_string(global_batch) + " over " + std::to_string(ranks) + " ranks)");
  p.steps = p.per_rank / p.micro;
  return p;
}

int64_t BatchPlan::position(int64_t batch, int rank, int64_t step) const {
  return batch * global + rank * per_rank + step * micro;
}

int64_t BatchPlan::batches_per_epoch(int64_t items) const {
  return global > 0 ? items / global : 0;
}

std::vector<int> shard_of_batch(const std::vector<int>& order, const BatchPlan& plan, int64_t batch,
                                int rank) {
  if (rank < 0 || rank >= plan.ranks)
    throw std::out_of_range("shard_of_batch: rank " + std::to_string(rank) + " of " +
                            std::to_string(plan.ranks));
  const int64_t begin = plan.position(batch, rank, 0);
  // A partial final global batch is dropped, whichever rank asks.
  if (batch < 0 || batch >= plan.batches_per_epoch(static_cast<int64_t>(order.size())))
    throw std::out_of_range("shard_of_batch: global batch " + std::to_string(batch) + " of " +
                            std::to_string(plan.global) + " items does not fit an epoch of " +
                            std::to_string(order.size()) + " items");
  return std::vector<int>(order.begin() + begin, order.begin() + begin + plan.per_rank);
}

std::string batch_report(const std::string& tool, const BatchPlan& plan, double lr,
                         bool batch_norm) {
  std::ostringstream s;
  s << tool << ": global batch " << plan.global << " = " << plan.ranks
    << (plan.ranks == 1 ? " rank x " : " ranks x ") << plan.per_rank;
  if (plan.steps > 1)
    s << " (micro-batch " << plan.micro << ", " << plan.steps << " accumulation steps)";
  s << "; lr " << lr << " for the global batch";
  if (batch_norm) s << " (BatchNorm statistics per micro-batch of " << plan.micro << ")";
  return s.str();
}

}  // namespace cullnet::pipeline
