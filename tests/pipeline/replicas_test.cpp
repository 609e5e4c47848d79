// Replicas (pipeline/replicas.h): R copies of the KPN running micro-batches on their own
// threads give, bit for bit, the gradient sum of the micro-batches run one after another on
// one thread, start from the first copy's values, average BatchNorm's running statistics,
// and pass a step's exception on.
#include "pipeline/replicas.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <array>
#include <memory>
#include <random>
#include <stdexcept>

#include "nn/models/kpn.h"
#include "pipeline/distributed.h"

namespace cullnet::pipeline {
namespace {

using nn::Tensor;
using nn::models::KeypointProposalNet;
using nn::models::KpnConfig;

KpnConfig tiny() {
  KpnConfig c;
  c.width = 1.0 / 32;
  c.input_size = 64;
  return c;
}

void fill(Tensor& t, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1, 1);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = u(rng);
}

std::unique_ptr<KeypointProposalNet> make_net(uint64_t seed) {
  auto net = std::make_unique<KeypointProposalNet>(tiny());
  net->init(seed);
  net->set_training(true);
  net->set_input_gradient(false);
  return net;
}

void copy_values(const std::vector<nn::NamedTensor>& from, const std::vector<nn::NamedTensor>& to) {
  for (size_t k = 0; k < from.size(); ++k)
    std::copy_n(from[k].value->data(), from[k].value->numel(), to[k].value->data());
}

// Micro-batch j: one (1, 3, 64, 64) image and its three output gradients.
struct Micro {
  Tensor x{nn::Shape{1, 3, 64, 64}};
  std::array<Tensor, 3> dy;
};

std::vector<Micro> micro_batches(KeypointProposalNet& shapes, int count) {
  std::vector<Micro> out(static_cast<size_t>(count));
  for (int j = 0; j < count; ++j) {
    Micro& m = out[static_cast<size_t>(j)];
    fill(m.x, 100 + j);
    const auto y = shapes.forward(m.x);
    for (int k = 0; k < 3; ++k) {
      m.dy[static_cast<size_t>(k)] = Tensor(y[static_cast<size_t>(k)]->shape());
      fill(m.dy[static_cast<size_t>(k)], 200 + 3 * j + k);
    }
  }
  return out;
}

void step(KeypointProposalNet& net, const Micro& m) {
  net.forward(m.x);
  net.backward(m.dy[0], m.dy[1], m.dy[2]);
}

// The layers run on one thread in both paths, so that their own sums are in one order.
class OneThreadEach : public ::testing::Test {
 protected:
  void SetUp() override {
    threads_ = omp_get_max_threads();
    omp_set_num_threads(1);
  }
  void TearDown() override { omp_set_num_threads(threads_); }
  int threads_ = 1;
};

void expect_same_sum(int replicas, int micro_count) {
  // The reference: one network, the micro-batches one after another, summed as
  // GradientAccumulator sums them.
  auto reference = make_net(1);
  const auto ref_tensors = reference->collect();
  const std::vector<Micro> micros = micro_batches(*reference, micro_count);
  auto start = make_net(1);  // the values every path starts from (forward moved reference's)
  copy_values(start->collect(), ref_tensors);
  GradientAccumulator acc;
  for (const Micro& m : micros) {
    nn::zero_grad(ref_tensors);
    step(*reference, m);
    acc.add(ref_tensors);
  }
  acc.finish(ref_tensors);

  // Replicas whose copies start from other weights: run() must set them to the first's.
  std::vector<std::unique_ptr<KeypointProposalNet>> nets;
  std::vector<std::vector<nn::NamedTensor>> lists;
  for (int r = 0; r < replicas; ++r) {
    nets.push_back(make_net(static_cast<uint64_t>(7 + r)));
    lists.push_back(nets.back()->collect());
  }
  copy_values(start->collect(), lists[0]);
  Replicas group(lists);
  group.run(micro_count, [&](int r, int64_t j) {
    EXPECT_EQ(r, static_cast<int>(j % replicas));
    step(*nets[static_cast<size_t>(r)], micros[static_cast<size_t>(j)]);
  });
  EXPECT_EQ(group.last_threads(), std::min(replicas, micro_count));
  EXPECT_EQ(omp_get_max_threads(), 1) << "the caller's thread count is left as it was";
  int params = 0;
  for (size_t k = 0; k < ref_tensors.size(); ++k) {
    if (ref_tensors[k].param == nullptr) continue;
    ++params;
    const Tensor &want = ref_tensors[k].param->grad, &got = lists[0][k].param->grad;
    for (int64_t i = 0; i < want.numel(); ++i)
      ASSERT_EQ(got[i], want[i]) << ref_tensors[k].name << "[" << i << "], " << replicas
                                 << " replicas, " << micro_count << " micro-batches";
  }
  EXPECT_GT(params, 50);
}

TEST_F(OneThreadEach, GradientIsTheSequentialSumBitForBit) {
  expect_same_sum(2, 2);  // one round
  expect_same_sum(2, 5);  // three rounds, the last with one replica
  expect_same_sum(3, 4);
  expect_same_sum(1, 3);  // no threads: the serial path
}

// Each copy's running statistics move from the first's by one micro-batch; the first's
// become their mean.
TEST_F(OneThreadEach, RunningStatisticsAreTheReplicasMean) {
  const std::vector<Micro> micros = micro_batches(*make_net(1), 2);
  std::vector<std::unique_ptr<KeypointProposalNet>> nets;
  std::vector<std::vector<nn::NamedTensor>> lists;
  for (int r = 0; r < 2; ++r) {
    nets.push_back(make_net(3));
    lists.push_back(nets.back()->collect());
  }
  // The expectation: two single networks from the same values, one micro-batch each.
  auto a = make_net(3), b = make_net(3);
  step(*a, micros[0]);
  step(*b, micros[1]);
  const auto ta = a->collect(), tb = b->collect();
  Replicas group(lists);
  group.run(2, [&](int r, int64_t j) { step(*nets[static_cast<size_t>(r)], micros[j]); });
  int buffers = 0;
  for (size_t k = 0; k < ta.size(); ++k) {
    if (ta[k].param != nullptr) continue;
    ++buffers;
    for (int64_t i = 0; i < ta[k].value->numel(); ++i)
      ASSERT_FLOAT_EQ((*lists[0][k].value)[i], 0.5f * ((*ta[k].value)[i] + (*tb[k].value)[i]))
          << ta[k].name << "[" << i << "]";
  }
  EXPECT_GT(buffers, 10);
}

TEST(Replicas, AStepsExceptionReachesTheCaller) {
  std::vector<std::unique_ptr<KeypointProposalNet>> nets;
  std::vector<std::vector<nn::NamedTensor>> lists;
  for (int r = 0; r < 2; ++r) {
    nets.push_back(make_net(1));
    lists.push_back(nets.back()->collect());
  }
  Replicas group(lists);
  const int threads = omp_get_max_threads();
  int ran = 0;
  try {
    group.run(4, [&](int r, int64_t j) {
      if (r == 1) throw std::runtime_error("micro-batch " + std::to_string(j) + " failed");
#pragma omp atomic
      ++ran;
    });
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_STREQ(e.what(), "micro-batch 1 failed");
  }
  EXPECT_EQ(ran, 1) << "the round with the failure is the last";
  EXPECT_EQ(omp_get_max_threads(), threads);
  EXPECT_THROW(group.run(0, [](int, int64_t) {}), std::invalid_argument);
}

TEST(Replicas, ListsMustMatch) {
  auto a = make_net(1);
  KpnConfig wider = tiny();
  wider.width = 1.0 / 16;
  KeypointProposalNet b(wider);
  try {
    Replicas group({a->collect(), b.collect()});
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("replica 1's tensor"), std::string::npos) << e.what();
  }
  EXPECT_THROW(Replicas({}), std::invalid_argument);
}

TEST(Replicas, CountFollowsTheThreadsAndTheMicroBatches) {
  EXPECT_EQ(replica_count(1, 8, "t"), 1);
  EXPECT_EQ(replica_count(3, 2, "t"), 2);
  EXPECT_EQ(replica_count(0, 64, "t"), omp_get_max_threads());
  EXPECT_EQ(replica_count(0, 1, "t"), 1);
  EXPECT_THROW(replica_count(-1, 4, "t"), std::invalid_argument);
}

}  // namespace
}  // namespace cullnet::pipeline
