// Data-parallel helpers without MPI: batch plans and shards, the single-process
// communicator, micro-batch accumulation. The MPI collectives are tested in tests/mpi/.
#include "pipeline/distributed.h"

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <numeric>
#include <set>

#include "data/bop.h"
#include "data/loader.h"
#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

TEST(BatchPlan, ValidPlans) {
  struct Case {
    int64_t global;
    int ranks;
    int64_t micro;
    int64_t per_rank, micro_out, steps;
  };
  const Case cases[] = {
      {16, 1, 0, 16, 16, 1}, {16, 2, 0, 8, 8, 1}, {16, 2, 4, 8, 4, 2},  {16, 4, 1, 4, 1, 4},
      {12, 3, 2, 4, 2, 2},   {1, 1, 0, 1, 1, 1},  {64, 64, 0, 1, 1, 1}, {6, 1, 3, 6, 3, 2},
  };
  for (const Case& c : cases) {
    const BatchPlan p = make_batch_plan(c.global, c.ranks, c.micro);
    EXPECT_EQ(p.global, c.global);
    EXPECT_EQ(p.ranks, c.ranks);
    EXPECT_EQ(p.per_rank, c.per_rank) << c.global << "/" << c.ranks;
    EXPECT_EQ(p.micro, c.micro_out);
    EXPECT_EQ(p.steps, c.steps);
    EXPECT_EQ(p.steps * p.micro * p.ranks, p.global);
  }
}

TEST(BatchPlan, RejectsIndivisibleOrEmptyBatches) {
  auto message = [](int64_t b, int r, int64_t m) {
    try {
      make_batch_plan(b, r, m);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message(10, 4, 0).find("global batch 10 is not divisible by the 4 ranks"),
            std::string::npos)
      << message(10, 4, 0);
  EXPECT_NE(message(16, 2, 3).find("micro-batch 3 does not divide the per-rank batch 8"),
            std::string::npos)
      << message(16, 2, 3);
  EXPECT_NE(message(0, 1, 0).find("global batch 0"), std::string::npos);
  EXPECT_NE(message(4, 0, 0).find("0 ranks"), std::string::npos);
  EXPECT_NE(message(4, 1, -2).find("micro-batch -2"), std::string::npos);
  EXPECT_NE(message(4, 1, 8).find("micro-batch 8"), std::string::npos);
}

// Every position of a global batch is processed exactly once, by rank r at step s, in the
// order micro-batch j = r * steps + s -- the same micro-batches whatever the rank count.
TEST(BatchPlan, PositionsCoverEachGlobalBatchOnceInMicroBatchOrder) {
  for (const auto& [global, ranks, micro] : std::vector<std::tuple<int64_t, int, int64_t>>{
           {8, 1, 2}, {8, 2, 2}, {8, 4, 2}, {12, 3, 1}}) {
    const BatchPlan p = make_batch_plan(global, ranks, micro);
    const BatchPlan single = make_batch_plan(global, 1, micro);
    for (int64_t g = 0; g < 3; ++g) {
      std::set<int64_t> seen;
      for (int r = 0; r < p.ranks; ++r)
        for (int64_t s = 0; s < p.steps; ++s) {
          const int64_t start = p.position(g, r, s);
          EXPECT_EQ(start, single.position(g, 0, r * p.steps + s));
          for (int64_t i = 0; i < p.micro; ++i) EXPECT_TRUE(seen.insert(start + i).second);
        }
      ASSERT_EQ(static_cast<int64_t>(seen.size()), global);
      EXPECT_EQ(*seen.begin(), g * global);
      EXPECT_EQ(*seen.rbegin(), (g + 1) * global - 1);
    }
  }
}

TEST(BatchPlan, BatchesPerEpochDropsThePartialBatch) {
  const BatchPlan p = make_batch_plan(8, 2);
  EXPECT_EQ(p.batches_per_epoch(0), 0);
  EXPECT_EQ(p.batches_per_epoch(7), 0);
  EXPECT_EQ(p.batches_per_epoch(8), 1);
  EXPECT_EQ(p.batches_per_epoch(23), 2);
  EXPECT_EQ(p.batches_per_epoch(24), 3);
}

TEST(Shard, RanksTakeConsecutiveBlocksOfTheShuffledOrder) {
  std::vector<int> order(20);
  std::iota(order.begin(), order.end(), 0);
  std::reverse(order.begin(), order.end());  // any permutation: shards index into it
  const BatchPlan p = make_batch_plan(6, 3);
  EXPECT_EQ(shard_of_batch(order, p, 0, 0), (std::vector<int>{19, 18}));
  EXPECT_EQ(shard_of_batch(order, p, 0, 2), (std::vector<int>{15, 14}));
  EXPECT_EQ(shard_of_batch(order, p, 2, 1), (std::vector<int>{5, 4}));
  // Concatenated over ranks: exactly the global batch.
  for (int64_t g = 0; g < p.batches_per_epoch(20); ++g) {
    std::vector<int> all;
    for (int r = 0; r < 3; ++r) {
      const auto s = shard_of_batch(order, p, g, r);
      all.insert(all.end(), s.begin(), s.end());
    }
    EXPECT_EQ(all, std::vector<int>(order.begin() + g * 6, order.begin() + (g + 1) * 6));
  }
  EXPECT_THROW(shard_of_batch(order, p, 3, 0), std::out_of_range);  // 18..23 > 20
  EXPECT_THROW(shard_of_batch(order, p, -1, 0), std::out_of_range);
  EXPECT_THROW(shard_of_batch(order, p, 0, 3), std::out_of_range);
}

TEST(BatchReport, NamesGlobalBatchRanksMicroBatchAndLr) {
  EXPECT_EQ(batch_report("train-kpn", make_batch_plan(16, 2, 4), 0.001),
            "train-kpn: global batch 16 = 2 ranks x 8 (micro-batch 4, 2 accumulation steps); "
            "lr 0.001 for the global batch (BatchNorm statistics per micro-batch of 4)");
  EXPECT_EQ(batch_report("train-cull", make_batch_plan(6, 1), 0.01, false),
            "train-cull: global batch 6 = 1 rank x 6; lr 0.01 for the global batch");
}

// Two parameters and a buffer, filled with `base + i * step`.
struct Toy {
  nn::Parameter w, b;
  nn::Tensor running;
  std::vector<nn::NamedTensor> tensors;
  Toy() {
    w.init(nn::Shape{3, 2, 1, 5}, true);
    b.init(nn::Shape{7}, false);
    running = nn::Tensor(nn::Shape{7});
    tensors = {{"w", &w.value, &w}, {"running", &running, nullptr}, {"b", &b.value, &b}};
  }
  void fill_grads(float base, float step) {
    for (nn::Parameter* p : {&w, &b})
      for (int64_t i = 0; i < p->grad.numel(); ++i) p->grad[i] = base + step * i;
  }
};

TEST(Communicator, SingleProcessIsRankZeroOfOneAndCollectivesAreIdentities) {
  Communicator comm(Communicator::Launch::kSingleProcess);
  EXPECT_EQ(comm.rank(), 0);
  EXPECT_EQ(comm.size(), 1);
  EXPECT_TRUE(comm.is_root());
  EXPECT_FALSE(comm.uses_mpi());
  EXPECT_EQ(comm.description(), "single process");

  Toy t;
  t.fill_grads(0.1f, 0.37f);
  t.w.value.fill(2.5f);
  t.running.fill(-1.0f);
  comm.broadcast(t.tensors);
  EXPECT_EQ(t.w.value[4], 2.5f);
  EXPECT_EQ(t.running[6], -1.0f);
  Toy ref;
  ref.fill_grads(0.1f, 0.37f);
  comm.average_gradients(t.tensors);
  EXPECT_EQ(std::memcmp(t.w.grad.data(), ref.w.grad.data(), 30 * sizeof(float)), 0);
  EXPECT_EQ(comm.last_reduce().messages, 0);
  // Two local micro-batches summed in grad: the mean halves them.
  comm.average_gradients(t.tensors, 2);
  for (int64_t i = 0; i < 7; ++i) EXPECT_EQ(t.b.grad[i], ref.b.grad[i] * 0.5f);
  EXPECT_THROW(comm.average_gradients(t.tensors, 0), std::invalid_argument);

  std::vector<double> v = {1.5, -2.0};
  comm.average(v);
  EXPECT_EQ(v, (std::vector<double>{1.5, -2.0}));
  EXPECT_EQ(comm.max(-7), -7);
  EXPECT_TRUE(any_rank(comm, true));
  EXPECT_FALSE(any_rank(comm, false));
  comm.barrier();
}

TEST(Communicator, RejectsBadBucketSize) {
  CommunicatorOptions o;
  o.bucket_bytes = 2;
  EXPECT_THROW(Communicator(Communicator::Launch::kSingleProcess, o), std::invalid_argument);
  Communicator comm(Communicator::Launch::kSingleProcess);
  o.bucket_bytes = int64_t{4} << 30;
  EXPECT_THROW(comm.set_options(o), std::invalid_argument);
  o.bucket_bytes = 64;
  o.bucketed = false;
  comm.set_options(o);
  EXPECT_FALSE(comm.options().bucketed);
}

TEST(Communicator, NotLaunchedByMpiMeansSingleProcess) {
  if (launched_by_mpi()) GTEST_SKIP() << "running under an MPI launcher";
  Communicator comm;  // kFromEnvironment
  EXPECT_EQ(comm.size(), 1);
  EXPECT_FALSE(comm.uses_mpi());
}

TEST(MeanScale, IsTheFloatOfOneOverN) {
  EXPECT_EQ(mean_scale(1), 1.0f);
  EXPECT_EQ(mean_scale(2), 0.5f);
  EXPECT_EQ(mean_scale(3), static_cast<float>(1.0 / 3.0));
  EXPECT_THROW(mean_scale(0), std::invalid_argument);
}

// The accumulator's sum is g_0 + g_1 + ... in that order, exactly as written by hand, and
// finish() scales it once -- what MPI does over two ranks, (g_0 + g_1) * 0.5.
TEST(GradientAccumulator, SumsMicroBatchesInOrderAndScalesOnce) {
  Toy t;
  GradientAccumulator acc;
  const float bases[3] = {0.1f, 1e-3f, -0.7f};
  for (float base : bases) {
    t.fill_grads(base, 0.013f);
    acc.add(t.tensors);
  }
  EXPECT_EQ(acc.count(), 3);
  t.fill_grads(99.0f, 0.0f);  // overwritten by finish
  acc.finish(t.tensors, mean_scale(3));
  EXPECT_EQ(acc.count(), 0);
  for (int64_t i = 0; i < t.w.grad.numel(); ++i) {
    float sum = bases[0] + 0.013f * i;
    sum += bases[1] + 0.013f * i;
    sum += bases[2] + 0.013f * i;
    EXPECT_EQ(t.w.grad[i], sum * mean_scale(3)) << i;
  }
  EXPECT_EQ(t.running[0], 0.0f);  // buffers untouched

  // Reused for the next step: starts again from zero.
  t.fill_grads(2.0f, 0.0f);
  acc.add(t.tensors);
  t.fill_grads(3.0f, 0.0f);
  acc.add(t.tensors);
  acc.finish(t.tensors);
  EXPECT_EQ(t.b.grad[3], 5.0f);
}

TEST(GradientAccumulator, ErrorsOnMisuse) {
  Toy t;
  GradientAccumulator acc;
  EXPECT_THROW(acc.finish(t.tensors), std::logic_error);
  acc.add(t.tensors);
  t.b.grad.resize(nn::Shape{8});
  EXPECT_THROW(acc.add(t.tensors), nn::ShapeError);
}

// A rank's loader (data/loader.h shard options) serves exactly its block of each global
// batch: same samples, same augmented pixels as the unsharded loader's global batch.
TEST(ShardedLoader, ServesEachRanksBlockOfTheGlobalBatch) {
  const std::string root = test::scratch_dir("distributed_loader");
  test::make_tiny_dataset(root, {{"train", 10}}, 48, 48, 5);
  const data::Dataset ds = data::read_bop(root, "train");
  const BatchPlan plan = make_batch_plan(4, 2);
  data::LoaderOptions lo;
  lo.width = lo.height = 32;
  lo.workers = 1;
  lo.seed = 9;
  lo.batch_size = static_cast<int>(plan.global);
  lo.drop_last = true;
  data::Loader whole(ds, lo);
  ASSERT_EQ(whole.batches_per_epoch(), plan.batches_per_epoch(10));
  std::vector<std::unique_ptr<data::Loader>> shards;
  for (int r = 0; r < plan.ranks; ++r) {
    data::LoaderOptions so = lo;
    so.batch_size = static_cast<int>(plan.per_rank);
    so.drop_last = false;  // implied by sharding
    so.shard_index = r;
    so.shard_count = plan.ranks;
    shards.push_back(std::make_unique<data::Loader>(ds, so));
    EXPECT_EQ(shards.back()->batches_per_epoch(), 2);
  }
  for (int epoch = 0; epoch < 2; ++epoch) {
    whole.start_epoch(epoch);
    const std::vector<int> order = whole.order_for(epoch);
    for (auto& s : shards) s->start_epoch(epoch);
    data::Batch g, b;
    for (int64_t batch = 0; whole.next(g); ++batch) {
      for (int r = 0; r < plan.ranks; ++r) {
        ASSERT_TRUE(shards[static_cast<size_t>(r)]->next(b));
        EXPECT_EQ(b.samples, shard_of_batch(order, plan, batch, r));
        const int64_t floats = b.images.numel();
        ASSERT_EQ(floats * plan.ranks, g.images.numel());
        EXPECT_EQ(std::memcmp(b.images.data(), g.images.data() + r * floats,
                              static_cast<size_t>(floats) * sizeof(float)),
                  0)
            << "epoch " << epoch << " batch " << batch << " rank " << r;
      }
    }
    for (auto& s : shards) EXPECT_FALSE(s->next(b));
  }
  data::LoaderOptions bad = lo;
  bad.shard_index = 2;
  bad.shard_count = 2;
  EXPECT_THROW(data::Loader(ds, bad), std::invalid_argument);
  std::filesystem::remove_all(root);
}

}  // namespace
}  // namespace cullnet::pipeline
