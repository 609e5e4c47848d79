// SGD and Adam: closed-form trajectories on a quadratic (momentum and weight decay), Adam
// against its formula, the step schedule and warm-up, and checkpoint save/restore
// continuing bit-identically.
#include "nn/optim/sgd.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstring>
#include <filesystem>

namespace cullnet::nn {
namespace {

namespace fs = std::filesystem;

// Closed form of SGD with momentum on f(w) = a/2 (w - c)^2 with weight decay wd:
// the step is a linear map of (e, v) with e = w - w*, w* = a c / kappa, kappa = a + wd:
//   v' = mu v + kappa e,   e' = (1 - lr kappa) e - lr mu v,
// whose matrix has trace 1 - lr kappa + mu and determinant mu. With v0 = 0,
//   e_k = alpha l1^k + beta l2^k  (l1, l2 its eigenvalues; alpha + beta = e0,
//   alpha l1 + beta l2 = e1 = (1 - lr kappa) e0),  and v_k = (e_{k-1} - e_k) / lr.
struct ClosedForm {
  double a, c, wd, lr, mu, w0;
  double kappa() const { return a + wd; }
  double w_star() const { return a * c / kappa(); }
  double e(int k) const {
    using C = std::complex<double>;
    const double tr = 1 - lr * kappa() + mu;
    const C root = std::sqrt(C(tr * tr - 4 * mu));
    const C l1 = (tr + root) / 2.0, l2 = (tr - root) / 2.0;
    const double e0 = w0 - w_star(), e1 = (1 - lr * kappa()) * e0;
    const C alpha = (e1 - l2 * e0) / (l1 - l2), beta = e0 - alpha;
    return (alpha * std::pow(l1, k) + beta * std::pow(l2, k)).real();
  }
  double w(int k) const { return w_star() + e(k); }
  double v(int k) const { return (e(k - 1) - e(k)) / lr; }
};

TEST(Sgd, QuadraticFollowsTheClosedFormWithMomentumAndWeightDecay) {
  // Three parameters: two with decay (one element each a different curvature), one
  // without; plus a buffer that must not move.
  const double lr = 0.1, mu = 0.9, wd = 0.05;
  Parameter p_decay, p_plain;
  p_decay.init({3}, true);
  p_plain.init({2}, false);
  const double a_decay[3] = {0.5, 2.0, 3.7}, c_decay[3] = {1.0, -2.0, 0.25};
  const double a_plain[2] = {1.5, 0.8}, c_plain[2] = {-1.0, 3.0};
  for (int i = 0; i < 3; ++i) p_decay.value[i] = 0.5f * static_cast<float>(i) - 1.f;
  for (int i = 0; i < 2; ++i) p_plain.value[i] = 2.f - static_cast<float>(i);
  Tensor buffer({4});
  buffer.fill(7.f);
  const std::vector<NamedTensor> tensors = {{"decay", &p_decay.value, &p_decay},
                                            {"buf", &buffer, nullptr},
                                            {"plain", &p_plain.value, &p_plain}};
  SgdOptions o;
  o.momentum = mu;
  o.weight_decay = wd;
  o.schedule.lr0 = lr;
  Sgd sgd(tensors, o);

  std::vector<ClosedForm> forms;
  for (int i = 0; i < 3; ++i)
    forms.push_back({a_decay[i], c_decay[i], wd, lr, mu, p_decay.value[i]});
  for (int i = 0; i < 2; ++i)
    forms.push_back({a_plain[i], c_plain[i], 0.0, lr, mu, p_plain.value[i]});
  const auto w_of = [&](int j) -> float& {
    return j < 3 ? p_decay.value[j] : p_plain.value[j - 3];
  };
  const auto g_of = [&](int j) -> float& { return j < 3 ? p_decay.grad[j] : p_plain.grad[j - 3]; };
  const auto v_of = [&](int j) {
    return j < 3 ? sgd.momentum("decay")[j] : sgd.momentum("plain")[j - 3];
  };

  for (int k = 1; k <= 30; ++k) {
    sgd.zero_grad();
    for (int j = 0; j < 5; ++j)  // g = a (w - c)
      g_of(j) = static_cast<float>(forms[j].a * (w_of(j) - forms[j].c));
    sgd.step();
    for (int j = 0; j < 5; ++j) {
      ASSERT_NEAR(w_of(j), forms[j].w(k), 2e-5) << "parameter element " << j << " step " << k;
      ASSERT_NEAR(v_of(j), forms[j].v(k), 2e-4) << "momentum element " << j << " step " << k;
    }
  }
  EXPECT_EQ(sgd.step_count(), 30);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(buffer[i], 7.f);
  EXPECT_THROW(sgd.momentum("buf"), std::out_of_range);
}

TEST(Sgd, FirstStepsByHand) {
  // mu = 0.5, wd = 0.1, lr = 0.2, w0 = 1, g = 2 each step:
  //   d = 2 + 0.1 * 1 = 2.1, v1 = 2.1, w1 = 1 - 0.42 = 0.58
  //   d = 2 + 0.058 = 2.058, v2 = 1.05 + 2.058 = 3.108, w2 = 0.58 - 0.6216 = -0.0416
  Parameter p;
  p.init({1}, true);
  p.value[0] = 1.f;
  SgdOptions o;
  o.momentum = 0.5;
  o.weight_decay = 0.1;
  o.schedule.lr0 = 0.2;
  Sgd sgd({{"w", &p.value, &p}}, o);
  p.grad[0] = 2.f;
  sgd.step();
  EXPECT_FLOAT_EQ(sgd.momentum("w")[0], 2.1f);
  EXPECT_FLOAT_EQ(p.value[0], 0.58f);
  sgd.step();  // grads accumulate until zeroed: still 2
  EXPECT_FLOAT_EQ(sgd.momentum("w")[0], 3.108f);
  EXPECT_NEAR(p.value[0], -0.0416f, 1e-6);
  sgd.zero_grad();
  EXPECT_EQ(p.grad[0], 0.f);
}

TEST(StepSchedule, LearningRateByEpochAndByIteration) {
  StepSchedule s;
  s.lr0 = 0.1;
  s.milestones = {3, 6};
  s.gamma = 0.1;
  EXPECT_EQ(s.lr_at(0), 0.1);
  EXPECT_EQ(s.lr_at(2), 0.1);
  EXPECT_EQ(s.lr_at(3), 0.1 * 0.1);
  EXPECT_EQ(s.lr_at(5), 0.1 * 0.1);
  EXPECT_EQ(s.lr_at(6), 0.1 * 0.1 * 0.1);
  EXPECT_EQ(s.lr_at(1000), 0.1 * 0.1 * 0.1);

  Parameter p;
  p.init({1}, false);
  SgdOptions o;
  o.schedule = s;
  o.schedule.unit = ScheduleUnit::kIteration;
  Sgd by_iteration({{"w", &p.value, &p}}, o);
  for (int k = 0; k < 8; ++k) {
    EXPECT_EQ(by_iteration.lr(), s.lr_at(k)) << "step " << k;
    by_iteration.step();
  }
  o.schedule.unit = ScheduleUnit::kEpoch;
  Sgd by_epoch({{"w", &p.value, &p}}, o);
  by_epoch.step();
  by_epoch.step();
  by_epoch.step();
  EXPECT_EQ(by_epoch.lr(), 0.1);  // steps do not count for an epoch schedule
  by_epoch.set_epoch(4);
  EXPECT_EQ(by_epoch.lr(), 0.1 * 0.1);

  StepSchedule bad = s;
  bad.milestones = {5, 5};
  EXPECT_THROW(bad.validate(), std::invalid_argument);
  bad.milestones = {-1};
  EXPECT_THROW(bad.validate(), std::invalid_argument);
  bad = s;
  bad.lr0 = 0;
  EXPECT_THROW(bad.validate(), std::invalid_argument);
  o.momentum = 1.0;
  EXPECT_THROW(Sgd({{"w", &p.value, &p}}, o), std::invalid_argument);
  o.momentum = 0.9;
  EXPECT_THROW(Sgd({{"w", &p.value, &p}, {"w", &p.value, &p}}, o), std::invalid_argument);
  EXPECT_EQ(parse_schedule_unit("iteration"), ScheduleUnit::kIteration);
  EXPECT_THROW(parse_schedule_unit("epochs"), std::invalid_argument);
}

// A small "model" whose gradient is a fixed non-separable function of the weights.
struct Model {
  Parameter conv, bias;
  Tensor running_mean;
  Model() {
    conv.init({2, 3, 1, 1}, true);
    bias.init({2}, false);
    running_mean = Tensor({2});
    for (int64_t i = 0; i < 6; ++i) conv.value[i] = 0.3f * static_cast<float>(i) - 0.7f;
    bias.value[0] = 0.5f;
    bias.value[1] = -0.25f;
  }
  std::vector<NamedTensor> collect() {
    return {{"conv.weight", &conv.value, &conv},
            {"conv.bias", &bias.value, &bias},
            {"bn.running_mean", &running_mean, nullptr}};
  }
  // g = A w - b with a coupling between neighbouring elements, accumulated into grad.
  void backward() {
    for (int64_t i = 0; i < 6; ++i)
      conv.grad[i] += 1.3f * conv.value[i] - 0.4f * conv.value[(i + 1) % 6] - 0.1f;
    for (int64_t i = 0; i < 2; ++i) bias.grad[i] += 0.9f * bias.value[i] + 0.2f * conv.value[i];
  }
};

SgdOptions checkpoint_options() {
  SgdOptions o;
  o.momentum = 0.9;
  o.weight_decay = 0.01;
  o.schedule.lr0 = 0.05;
  o.schedule.milestones = {7, 10};
  o.schedule.unit = ScheduleUnit::kIteration;
  return o;
}

void train(Model& m, Sgd& sgd, int steps) {
  for (int k = 0; k < steps; ++k) {
    sgd.zero_grad();
    m.backward();
    sgd.step();
  }
}

class SgdCheckpoint : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = (fs::temp_directory_path() / "cullnet-sgd-XXXXXX").string();
    ASSERT_NE(::mkdtemp(pattern.data()), nullptr);
    dir_ = pattern;
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

TEST_F(SgdCheckpoint, SaveAndRestoreMidRunContinuesBitIdentically) {
  Model straight;
  Sgd straight_sgd(straight.collect(), checkpoint_options());
  train(straight, straight_sgd, 12);  // crosses both milestones

  Model first;
  Sgd first_sgd(first.collect(), checkpoint_options());
  train(first, first_sgd, 5);
  TensorFile ckpt;
  ckpt.metadata["arch"] = "test";
  add_weights(ckpt, first.collect());
  first_sgd.save_state(ckpt);
  const std::string path = (dir_ / "ckpt.cnt").string();
  save_tensor_file(path, ckpt);

  Model resumed;
  const TensorFile loaded = load_tensor_file(path);
  apply_weights(loaded, path, resumed.collect());
  Sgd resumed_sgd(resumed.collect(), checkpoint_options());
  resumed_sgd.load_state(loaded, path);
  EXPECT_EQ(resumed_sgd.step_count(), 5);
  EXPECT_EQ(resumed_sgd.lr(), first_sgd.lr());
  train(resumed, resumed_sgd, 7);

  EXPECT_EQ(resumed_sgd.step_count(), 12);
  EXPECT_EQ(resumed_sgd.lr(), straight_sgd.lr());
  EXPECT_EQ(std::memcmp(resumed.conv.value.data(), straight.conv.value.data(), 6 * 4), 0);
  EXPECT_EQ(std::memcmp(resumed.bias.value.data(), straight.bias.value.data(), 2 * 4), 0);
  EXPECT_EQ(std::memcmp(resumed_sgd.momentum("conv.weight").data(),
                        straight_sgd.momentum("conv.weight").data(), 6 * 4),
            0);
  EXPECT_EQ(std::memcmp(resumed_sgd.momentum("conv.bias").data(),
                        straight_sgd.momentum("conv.bias").data(), 2 * 4),
            0);
  // And the run did move: a resumed copy that skipped the restore would differ.
  Model fresh;
  EXPECT_NE(std::memcmp(fresh.conv.value.data(), straight.conv.value.data(), 6 * 4), 0);
}

TEST_F(SgdCheckpoint, MismatchedStateThrowsNamingIt) {
  Model m;
  Sgd sgd(m.collect(), checkpoint_options());
  train(m, sgd, 3);
  TensorFile good;
  sgd.save_state(good);

  const auto error = [&](const TensorFile& f, const SgdOptions& o = checkpoint_options()) {
    Model target;
    Sgd s(target.collect(), o);
    try {
      s.load_state(f, "ckpt.cnt");
    } catch (const FormatError& e) {
      EXPECT_EQ(s.step_count(), 0) << "a failed restore must change nothing";
      EXPECT_EQ(s.momentum("conv.weight")[0], 0.f);
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_EQ(error(good), "");

  TensorFile missing = good;
  missing.tensors.erase(missing.tensors.begin() + 1);  // conv.bias's buffer
  EXPECT_NE(error(missing).find("ckpt.cnt: no momentum buffer for parameter 'conv.bias'"),
            std::string::npos)
      << error(missing);

  TensorFile unknown = good;
  unknown.tensors.emplace_back("optim/sgd/momentum/head.weight", Tensor({1}));
  EXPECT_NE(error(unknown).find("momentum buffer for unknown parameter 'head.weight'"),
            std::string::npos)
      << error(unknown);

  TensorFile wrong_shape = good;
  wrong_shape.tensors[0].second = Tensor({6});
  EXPECT_NE(error(wrong_shape)
                .find("momentum buffer of parameter 'conv.weight': expected shape (2, 3, 1, 1), "
                      "found (6)"),
            std::string::npos)
      << error(wrong_shape);

  TensorFile no_step = good;
  no_step.metadata.erase("optim/sgd/step");
  EXPECT_NE(error(no_step).find("missing optimiser metadata 'optim/sgd/step'"), std::string::npos);

  TensorFile bad_number = good;
  bad_number.metadata["optim/sgd/step"] = "3x";
  EXPECT_NE(error(bad_number).find("'3x' is not an integer"), std::string::npos);

  TensorFile bad_lr = good;
  bad_lr.metadata["optim/sgd/lr"] = "0.5";
  EXPECT_NE(error(bad_lr).find("does not follow the schedule"), std::string::npos);

  SgdOptions other = checkpoint_options();
  other.momentum = 0.8;
  EXPECT_NE(error(good, other).find("'optim/sgd/momentum' is 0.90000000000000002 in the file"),
            std::string::npos)
      << error(good, other);
  other = checkpoint_options();
  other.schedule.milestones = {7};
  EXPECT_NE(error(good, other).find("milestones are '7,10' in the file but '7' here"),
            std::string::npos);
  other = checkpoint_options();
  other.schedule.warmup_steps = 4;
  EXPECT_NE(error(good, other).find("warm-up is 0 steps in the file but 4 here"), std::string::npos)
      << error(good, other);
  other = checkpoint_options();
  other.algorithm = OptimiserAlgorithm::kAdam;
  EXPECT_NE(error(good, other).find("optimiser is 'sgd' in the file but 'adam' here"),
            std::string::npos)
      << error(good, other);
  // A checkpoint from before the algorithm and warm-up keys: SGD without warm-up.
  TensorFile old = good;
  old.metadata.erase("optim/sgd/algorithm");
  old.metadata.erase("optim/sgd/warmup_steps");
  EXPECT_EQ(error(old), "");
}

// Adam against the formula of nn/optim/sgd.h, evaluated in double: constant gradient 2,
// weight decay 0.1, five steps (Adam's first step moves w by lr whatever the gradient).
TEST(Adam, StepsFollowTheFormula) {
  Parameter p;
  p.init({1}, true);
  p.value[0] = 1.f;
  SgdOptions o;
  o.algorithm = OptimiserAlgorithm::kAdam;
  o.momentum = 0.9;
  o.beta2 = 0.999;
  o.eps = 1e-8;
  o.weight_decay = 0.1;
  o.schedule.lr0 = 0.05;
  Sgd adam({{"w", &p.value, &p}}, o);
  double w = 1, v = 0, u = 0;
  for (int t = 1; t <= 5; ++t) {
    p.grad[0] = 2.f;
    adam.step();
    const double d = 2 + 0.1 * w;
    v = 0.9 * v + 0.1 * d;
    u = 0.999 * u + 0.001 * d * d;
    w -= 0.05 / (1 - std::pow(0.9, t)) * v /
         (std::sqrt(u) / std::sqrt(1 - std::pow(0.999, t)) + 1e-8);
    EXPECT_NEAR(p.value[0], w, 2e-6) << "step " << t;
    EXPECT_NEAR(adam.momentum("w")[0], v, 1e-6);
    EXPECT_NEAR(adam.second_moment("w")[0], u, 1e-6);
    if (t == 1) {
      EXPECT_NEAR(p.value[0], 1 - 0.05, 1e-6);
    }
  }
  EXPECT_TRUE(Sgd({{"w", &p.value, &p}}, SgdOptions{}).second_moment("w").empty());
  o.eps = 0;
  EXPECT_THROW(Sgd({{"w", &p.value, &p}}, o), std::invalid_argument);
}

// The warm-up: lr * (s + 1) / W for the first W steps, then the schedule.
TEST(StepSchedule, LinearWarmupOverTheFirstSteps) {
  Parameter p;
  p.init({1}, true);
  SgdOptions o;
  o.momentum = 0;
  o.weight_decay = 0;
  o.schedule.lr0 = 0.4;
  o.schedule.unit = ScheduleUnit::kIteration;
  o.schedule.milestones = {6};
  o.schedule.warmup_steps = 4;
  Sgd sgd({{"w", &p.value, &p}}, o);
  const std::vector<double> expected = {0.1, 0.2, 0.30000000000000004, 0.4,
                                        0.4, 0.4, 0.04000000000000001};
  for (double lr : expected) {
    EXPECT_DOUBLE_EQ(sgd.lr(), lr);
    sgd.step();
  }
  o.schedule.warmup_steps = -1;
  EXPECT_THROW(Sgd({{"w", &p.value, &p}}, o), std::invalid_argument);
}

TEST_F(SgdCheckpoint, AdamSaveAndRestoreContinuesBitIdentically) {
  SgdOptions o = checkpoint_options();
  o.algorithm = OptimiserAlgorithm::kAdam;
  o.schedule.warmup_steps = 3;
  Model straight;
  Sgd straight_adam(straight.collect(), o);
  train(straight, straight_adam, 12);
  Model first;
  Sgd first_adam(first.collect(), o);
  train(first, first_adam, 5);
  TensorFile ckpt;
  first_adam.save_state(ckpt);
  Model resumed;
  resumed.conv.value = first.conv.value;
  resumed.bias.value = first.bias.value;
  Sgd resumed_adam(resumed.collect(), o);
  resumed_adam.load_state(ckpt, "ckpt.cnt");
  train(resumed, resumed_adam, 7);
  EXPECT_EQ(std::memcmp(resumed.conv.value.data(), straight.conv.value.data(), 6 * 4), 0);
  EXPECT_EQ(std::memcmp(resumed_adam.second_moment("conv.weight").data(),
                        straight_adam.second_moment("conv.weight").data(), 6 * 4),
            0);
  // Without its second moments the state does not load.
  TensorFile partial = ckpt;
  partial.tensors.erase(
      std::remove_if(partial.tensors.begin(), partial.tensors.end(),
                     [](const auto& t) { return t.first == "optim/sgd/second_moment/conv.bias"; }),
      partial.tensors.end());
  Model m;
  Sgd a(m.collect(), o);
  try {
    a.load_state(partial, "ckpt.cnt");
    ADD_FAILURE() << "loaded without a second moment";
  } catch (const FormatError& e) {
    EXPECT_NE(std::string(e.what()).find("no second-moment buffer for parameter 'conv.bias'"),
              std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace cullnet::nn
