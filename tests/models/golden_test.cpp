// Whole-network golden tests: both networks against the independent PyTorch
// implementation of make_golden.py (weights, inputs, outputs, loss, every gradient and
// the BatchNorm running statistics after one train-mode forward). The golden values were
// computed in float64 from the same float32 weights; the tolerances below absorb our
// float32 arithmetic only, and run with the fast kernels and with the reference loops.
#include <gtest/gtest.h>

#include <cstdio>
#include <map>
#include <string>

#include "model_test_util.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"

namespace cullnet::nn::models {
namespace {

// Relative to each tensor's largest |value| (model_test_util.h).
constexpr double kForwardTol = 1e-4;  // outputs, eval and train mode
constexpr double kGradTol = 1e-3;     // parameter and input gradients
constexpr double kRunningTol = 1e-5;  // BatchNorm running statistics after the step
constexpr double kLossTol = 1e-5;     // relative

std::string golden(const std::string& name) {
  return std::string(CULLNET_TEST_DIR) + "/models/golden/" + name;
}

const Tensor& need(const TensorFile& f, const std::string& name) {
  const Tensor* t = f.find(name);
  if (!t) throw std::runtime_error("golden file lacks tensor " + name);
  return *t;
}

struct Worst {
  std::map<std::string, double> by_kind;
  void add(const std::string& kind, double e) { by_kind[kind] = std::max(by_kind[kind], e); }
  void print(const std::string& tag) const {
    for (const auto& [k, v] : by_kind)
      std::printf("[%s] max relative error %-8s %.3g\n", tag.c_str(), k.c_str(), v);
  }
};

void expect_close(const Tensor& ours, const Tensor& ref, double tol, const std::string& what,
                  const std::string& kind, Worst& worst) {
  ASSERT_EQ(ours.shape(), ref.shape()) << what;
  const double e = test::max_relative_error(ours, ref);
  worst.add(kind, e);
  EXPECT_LE(e, tol) << what;
}

// The loss L = sum_k sum(r_k * out_k), in double.
double weighted_sum(const std::vector<const Tensor*>& outs, const TensorFile& g) {
  double l = 0;
  for (size_t k = 0; k < outs.size(); ++k) {
    const Tensor& r = need(g, "r" + std::to_string(k));
    for (int64_t i = 0; i < r.numel(); ++i) l += static_cast<double>(r[i]) * (*outs[k])[i];
  }
  return l;
}

// Gradients, and for buffers the values after the step, against the golden file.
void check_tensors(LoadedNetwork& net, const TensorFile& g, const Tensor& dx, Worst& worst) {
  int checked = 0;
  for (const NamedTensor& t : net.collect()) {
    if (t.param) {
      expect_close(t.param->grad, need(g, "grad:" + t.name), kGradTol, "grad " + t.name, "grad",
                   worst);
    } else {
      expect_close(*t.value, need(g, "after:" + t.name), kRunningTol, "running " + t.name,
                   "running", worst);
    }
    ++checked;
  }
  EXPECT_GT(checked, 0);
  expect_close(dx, need(g, "grad:input"), kGradTol, "grad input", "d_input", worst);
}

class Golden : public ::testing::TestWithParam<bool> {};  // param: reference kernels

TEST_P(Golden, KpnMatchesPyTorch) {
  const bool reference = GetParam();
  LoadedNetwork net = load_network(golden("kpn_weights.cnt"));
  ASSERT_TRUE(net.kpn);
  net.kpn->set_use_reference(reference);
  const TensorFile g = load_tensor_file(golden("kpn_golden.cnt"));
  const Tensor& x = need(g, "input");
  Worst worst;

  // Inference mode (running statistics), through the file-level forward.
  const auto eval = net.forward(x, "golden input");
  ASSERT_EQ(eval.size(), 3u);
  for (int k = 0; k < 3; ++k)
    expect_close(*eval[k].second, need(g, "eval:out" + std::to_string(k)), kForwardTol,
                 "eval output " + std::to_string(k), "eval", worst);

  // Training mode (batch statistics), loss, backward.
  net.set_training(true);
  zero_grad(net.collect());
  const auto out = net.kpn->forward(x);
  for (int k = 0; k < 3; ++k)
    expect_close(*out[k], need(g, "train:out" + std::to_string(k)), kForwardTol,
                 "train output " + std::to_string(k), "train", worst);
  const double loss = weighted_sum({out[0], out[1], out[2]}, g);
  EXPECT_NEAR(loss, need(g, "loss")[0], kLossTol * std::abs(need(g, "loss")[0]));
  const Tensor& dx = net.kpn->backward(need(g, "r0"), need(g, "r1"), need(g, "r2"));
  check_tensors(net, g, dx, worst);
  worst.print(reference ? "kpn reference" : "kpn fast");
}

TEST_P(Golden, CullNetMatchesPyTorch) {
  const bool reference = GetParam();
  LoadedNetwork net = load_network(golden("cullnet_weights.cnt"));
  ASSERT_TRUE(net.cullnet);
  EXPECT_EQ(net.cullnet->config().channels_per_group, 2);
  net.cullnet->set_use_reference(reference);
  const TensorFile g = load_tensor_file(golden("cullnet_golden.cnt"));
  const Tensor& x = need(g, "input");
  Worst worst;

  const auto eval = net.forward(x, "golden input");
  ASSERT_EQ(eval[0].first, "score");
  expect_close(*eval[0].second, need(g, "eval:out0"), kForwardTol, "eval score", "eval", worst);

  net.set_training(true);
  zero_grad(net.collect());
  const Tensor& score = net.cullnet->forward(x);
  expect_close(score, need(g, "train:out0"), kForwardTol, "train score", "train", worst);
  const double loss = weighted_sum({&score}, g);
  EXPECT_NEAR(loss, need(g, "loss")[0], kLossTol * std::abs(need(g, "loss")[0]));
  const Tensor& dx = net.cullnet->backward(need(g, "r0"));
  check_tensors(net, g, dx, worst);
  worst.print(reference ? "cullnet reference" : "cullnet fast");
}

INSTANTIATE_TEST_SUITE_P(Kernels, Golden, ::testing::Values(false, true),
                         [](const auto& info) { return info.param ? "Reference" : "Fast"; });

}  // namespace
}  // namespace cullnet::nn::models
