// MPI collectives of pipeline/distributed.h, run by ctest under `mpirun -np 2`:
// broadcast of weights, bucketed gradient averaging against the per-tensor reference,
// small averages, and the agreement check before a broadcast.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstring>
#include <memory>

#include "pipeline/distributed.h"

namespace cullnet::pipeline {
namespace {

Communicator* g_comm = nullptr;  // one MPI communicator per process (main below)

// A parameter set of odd sizes; values and grads depend on (rank, tensor, element).
struct Toy {
  std::vector<std::unique_ptr<nn::Parameter>> params;
  std::vector<std::unique_ptr<nn::Tensor>> buffers;
  std::vector<nn::NamedTensor> tensors;
  explicit Toy(int extra_elements = 0) {
    const int64_t sizes[] = {5, 1, 37, 16, 3 + extra_elements, 6};
    for (int k = 0; k < 6; ++k) {
      params.push_back(std::make_unique<nn::Parameter>());
      params.back()->init(nn::Shape{sizes[k]}, k % 2 == 0);
      tensors.push_back({"p" + std::to_string(k), &params.back()->value, params.back().get()});
      if (k == 2) {
        buffers.push_back(std::make_unique<nn::Tensor>(nn::Shape{4}));
        tensors.push_back({"running", buffers.back().get(), nullptr});
      }
    }
  }
};

// Divisions, not products: the compiler may not contract them into FMAs differently at
// different call sites, so the expected values below are the same bits as the filled ones.
float value_of(int rank, size_t tensor, int64_t i) {
  return static_cast<float>(rank * 1000 + static_cast<int64_t>(tensor) * 10 + i) / 4.0f;
}
float grad_of(int rank, size_t tensor, int64_t i) {
  return static_cast<float>(rank * 7919 + static_cast<int64_t>(tensor) * 104729 + i * 31 + 1) /
         3.0f;
}

void fill(Toy& t, int rank) {
  for (size_t k = 0; k < t.tensors.size(); ++k) {
    nn::Tensor& v = *t.tensors[k].value;
    for (int64_t i = 0; i < v.numel(); ++i) v[i] = value_of(rank, k, i);
    if (t.tensors[k].param) {
      nn::Tensor& g = t.tensors[k].param->grad;
      for (int64_t i = 0; i < g.numel(); ++i) g[i] = grad_of(rank, k, i);
    }
  }
}

TEST(Mpi, TwoRanks) {
  ASSERT_TRUE(g_comm->uses_mpi());
  EXPECT_EQ(g_comm->size(), 2);
  EXPECT_EQ(g_comm->is_root(), g_comm->rank() == 0);
}

TEST(Mpi, BroadcastGivesEveryRankRankZerosValuesOfParametersAndBuffers) {
  Toy t;
  fill(t, g_comm->rank());
  g_comm->broadcast(t.tensors);
  for (size_t k = 0; k < t.tensors.size(); ++k) {
    const nn::Tensor& v = *t.tensors[k].value;
    for (int64_t i = 0; i < v.numel(); ++i) ASSERT_EQ(v[i], value_of(0, k, i)) << k << "," << i;
    if (t.tensors[k].param) {  // grads are not touched
      EXPECT_EQ(t.tensors[k].param->grad[0], grad_of(g_comm->rank(), k, 0));
    }
  }
}

TEST(Mpi, BroadcastRefusesTensorsThatDifferBetweenRanks) {
  Toy t(g_comm->rank() == 1 ? 2 : 0);  // rank 1's p4 has 5 elements instead of 3
  fill(t, g_comm->rank());
  try {
    g_comm->broadcast(t.tensors);
    FAIL() << "no error";
  } catch (const DistributedError& e) {
    const std::string m = e.what();
    if (g_comm->rank() == 1)
      EXPECT_NE(m.find("'p4 (5) parameter' here but 'p4 (3) parameter' on rank 0"),
                std::string::npos)
          << m;
    else
      EXPECT_NE(m.find("rank 1 holds other tensors than rank 0"), std::string::npos) << m;
  }
  EXPECT_EQ(t.params[0]->value[1], value_of(g_comm->rank(), 0, 1));  // nothing copied
  g_comm->barrier();                                                 // still usable
}

// (g_0 + g_1) * scale, bit for bit: the sum of two floats does not depend on the order.
void expect_mean(const Toy& t, float scale) {
  for (size_t k = 0; k < t.tensors.size(); ++k) {
    if (!t.tensors[k].param) continue;
    const nn::Tensor& g = t.tensors[k].param->grad;
    for (int64_t i = 0; i < g.numel(); ++i)
      ASSERT_EQ(g[i], (grad_of(0, k, i) + grad_of(1, k, i)) * scale) << k << "," << i;
  }
}

TEST(Mpi, AverageGradientsBucketedAndReferenceAgreeExactly) {
  const CommunicatorOptions saved = g_comm->options();
  const int64_t total = 5 + 1 + 37 + 16 + 3 + 6;
  struct Case {
    bool bucketed;
    int64_t bucket_bytes;
    int64_t messages;
  };
  // Tensors of 5, 1, 37, 16, 3, 6 floats; one of at least half a bucket goes alone, in
  // place, the others are packed in order into buckets.
  const Case cases[] = {
      {true, 4, 6},                       // 1 float: every tensor alone
      {true, 28, 5},                      // 7 floats: 5, 37, 16, 6 alone, {1, 3} packed
      {true, 64, 3},                      // 16 floats: 37, 16 alone, {5, 1, 3, 6} packed
      {true, 52, 4},                      // 13 floats: 37, 16 alone, {5, 1, 3} and {6} packed
      {true, 4 * 62, 2},                  // 62 floats: 37 alone, {5, 1, 16, 3, 6} packed
      {true, 4 * 75, 1},                  // every tensor below half a bucket: one message
      {true, 1 << 20, 1}, {false, 4, 6},  // reference: one message per tensor
  };
  for (const Case& c : cases) {
    CommunicatorOptions o = saved;
    o.bucketed = c.bucketed;
    o.bucket_bytes = c.bucket_bytes;
    g_comm->set_options(o);
    Toy t;
    fill(t, g_comm->rank());
    g_comm->average_gradients(t.tensors);
    expect_mean(t, 0.5f);
    EXPECT_EQ(g_comm->last_reduce().messages, c.messages) << c.bucket_bytes;
    EXPECT_EQ(g_comm->last_reduce().bytes, total * 4);
    EXPECT_EQ((*t.buffers[0])[1], value_of(g_comm->rank(), 3, 1));  // buffers: untouched
  }
  g_comm->set_options(saved);
}

TEST(Mpi, AverageGradientsOverLocalStepsScalesByRanksTimesSteps) {
  Toy t;
  fill(t, g_comm->rank());
  g_comm->average_gradients(t.tensors, 3);
  expect_mean(t, mean_scale(6));
}

TEST(Mpi, AverageAndMaxOfSmallValues) {
  std::vector<double> v = {1.0 + g_comm->rank(), -4.0 * g_comm->rank()};
  g_comm->average(v);
  EXPECT_EQ(v, (std::vector<double>{1.5, -2.0}));
  EXPECT_EQ(g_comm->max(10 - g_comm->rank()), 10);
  EXPECT_EQ(g_comm->max(g_comm->rank()), 1);
}

TEST(Mpi, AnyRankIsTrueEverywhereWhenTrueSomewhere) {
  EXPECT_TRUE(any_rank(*g_comm, g_comm->rank() == 1));
  EXPECT_TRUE(any_rank(*g_comm, g_comm->rank() == 0));
  EXPECT_FALSE(any_rank(*g_comm, false));
  EXPECT_TRUE(any_rank(*g_comm, true));
}

}  // namespace
}  // namespace cullnet::pipeline

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  cullnet::pipeline::CommunicatorOptions o;
  o.timeout_s = 60;  // a rank that fails an assertion and skips a collective ends the job
  cullnet::pipeline::Communicator comm(cullnet::pipeline::Communicator::Launch::kFromEnvironment,
                                       o);
  cullnet::pipeline::g_comm = &comm;
  if (!comm.uses_mpi()) {
    std::fprintf(stderr, "test_mpi_collectives: run me under mpirun -np 2\n");
    return 1;
  }
  const int rc = RUN_ALL_TESTS();
  // Every rank must agree, or one exits early while the other waits in MPI_Finalize.
  return static_cast<int>(comm.max(rc));
}
