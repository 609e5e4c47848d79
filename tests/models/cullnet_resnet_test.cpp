// CullNetResNet: GroupNorm grouping, torchvision names, FLOPs and parameter counts
// (reference figures from make_golden.py's PyTorch build), one full-width forward.
#include "nn/models/cullnet_resnet.h"

#include <gtest/gtest.h>

#include <set>

#include "model_test_util.h"

namespace cullnet::nn::models {
namespace {

bool is_norm_weight(const std::string& name) {
  const auto ends = [&](const std::string& tail) {
    return name.size() >= tail.size() &&
           name.compare(name.size() - tail.size(), tail.size(), tail) == 0;
  };
  return ends("gn1.weight") || ends("gn2.weight") || ends("gn3.weight") ||
         ends("downsample.1.weight");
}
bool is_last_block_norm(const std::string& name) {
  return name.find(".gn3.weight") != std::string::npos;
}

// init() zero-starts every block's last gamma, which zeroes the gradients of the block's
// other layers; tests that compare those gradients start from gamma 1 instead.
void ungate_blocks(CullNetResNet& net) {
  for (const NamedTensor& t : net.collect())
    if (is_last_block_norm(t.name)) t.param->value.fill(1.0f);
}

TEST(CullNetConfig, GroupsAlwaysDivideChannels) {
  CullNetConfig c;  // 32 channels per group
  EXPECT_EQ(c.groups(64), 2);
  EXPECT_EQ(c.groups(2048), 64);
  EXPECT_EQ(c.groups(16), 1);  // fewer channels than a group: one group
  c.channels_per_group = 3;
  EXPECT_EQ(c.groups(16), 4);  // round(16 / 3) = 5 does not divide 16
  for (int64_t ch = 1; ch <= 300; ++ch)
    for (int64_t cpg : {1, 2, 3, 7, 32}) {
      c.channels_per_group = cpg;
      const int64_t g = c.groups(ch);
      ASSERT_GE(g, 1);
      ASSERT_EQ(ch % g, 0) << ch << " " << cpg;
      if (ch % cpg == 0) {
        ASSERT_EQ(g, ch / cpg);
      }
    }
}

TEST(CullNetConfig, RejectsBadValues) {
  CullNetConfig c;
  c.input_size = 16;
  EXPECT_THROW(c.validate(), std::invalid_argument);
  c = CullNetConfig{};
  c.channels_per_group = 0;
  EXPECT_THROW(CullNetResNet{c}, std::invalid_argument);
  c = CullNetConfig{};
  c.width = -1;
  EXPECT_THROW(c.validate(), std::invalid_argument);
}

TEST(CullNet, TorchvisionNames) {
  CullNetConfig c;
  c.width = 0.0625;
  CullNetResNet net(c);
  std::vector<std::string> order;
  std::set<std::string> names;
  for (const NamedTensor& t : net.collect()) {
    order.push_back(t.name);
    names.insert(t.name);
    EXPECT_NE(t.param, nullptr) << t.name << ": GroupNorm has no buffers";
  }
  EXPECT_EQ(names.size(), 161u);  // torchvision resnet50 parameters
  EXPECT_EQ(order.front(), "conv1.weight");
  EXPECT_EQ(order.back(), "fc.bias");
  for (const char* n :
       {"gn1.weight", "gn1.bias", "layer1.0.conv1.weight", "layer1.0.gn1.weight",
        "layer1.0.gn3.bias", "layer1.0.downsample.0.weight", "layer1.0.downsample.1.weight",
        "layer1.0.downsample.1.bias", "layer2.3.conv2.weight", "layer3.5.gn2.bias",
        "layer4.0.downsample.0.weight", "layer4.2.conv3.weight", "fc.weight"})
    EXPECT_EQ(names.count(n), 1u) << n;
  for (const char* n : {"layer1.1.downsample.0.weight", "layer3.6.conv1.weight", "bn1.weight"})
    EXPECT_EQ(names.count(n), 0u) << n;
}

// Width 1.0, 4-channel input at 112x112. Exact FLOPs of conv + fc and parameter count
// from the PyTorch build; the issue quotes 2.18 GFLOP (the 2.171 of conv + fc plus the
// norm/activation element-wise work rounds there), checked to 0.5%.
// The authors' code (after Goyal et al.): the last GroupNorm gamma of each bottleneck
// starts at 0, so every residual block starts as the identity; every other gamma at 1.
TEST(CullNet, LastNormOfEachBlockStartsAtZeroGamma) {
  CullNetConfig c;
  c.width = 0.0625;
  c.channels_per_group = 4;
  c.input_size = 32;
  CullNetResNet net(c);
  net.init(5);
  int zeroed = 0, ones = 0;
  for (const NamedTensor& t : net.collect()) {
    if (!is_norm_weight(t.name)) continue;
    const float want = is_last_block_norm(t.name) ? 0.0f : 1.0f;
    (want == 0 ? zeroed : ones) += 1;
    for (int64_t i = 0; i < t.param->value.numel(); ++i)
      ASSERT_EQ(t.param->value[i], want) << t.name << "[" << i << "]";
  }
  EXPECT_EQ(zeroed, 16);        // one per bottleneck: 3 + 4 + 6 + 3
  EXPECT_EQ(ones, 1 + 32 + 4);  // stem, gn1 and gn2 of each block, the 4 downsample norms
  // So a block passes its input through: with identical inputs the network's score is
  // that of the stem alone, whatever the blocks' convolutions hold.
  CullNetResNet other(c);
  other.init(6);
  for (const NamedTensor& t : other.collect())
    if (t.name.rfind("layer", 0) == 0 && t.name.find(".conv") != std::string::npos)
      t.param->value.fill(0.5f);
  auto copy_outside_blocks = [&](CullNetResNet& dst, CullNetResNet& src) {
    std::vector<NamedTensor> d = dst.collect(), s = src.collect();
    for (size_t i = 0; i < d.size(); ++i)
      if (d[i].name.rfind("layer", 0) != 0 || d[i].name.find("downsample") != std::string::npos)
        d[i].param->value = s[i].param->value;
  };
  copy_outside_blocks(other, net);
  net.set_training(false);
  other.set_training(false);
  Tensor x({2, 4, 32, 32});
  test::fill_uniform(x, 3, 0, 1);
  const Tensor a = net.forward(x);
  const Tensor& b = other.forward(x);
  EXPECT_LE(test::max_relative_error(a, b), 1e-6);
}

TEST(CullNet, FullWidthFlopsAndParameters) {
  CullNetResNet net(CullNetConfig{});
  EXPECT_NEAR(net.flops(1) * 1e-9, 2.171375616, 1e-6);
  EXPECT_NEAR(net.flops(1) * 1e-9, 2.18, 2.18 * 0.005);
  EXPECT_EQ(net.parameter_count(), 23513217);
}

TEST(CullNet, FullWidthForwardOnce) {
  CullNetConfig c;
  c.input_size = test::sanitized() ? 64 : 112;
  CullNetResNet net(c);
  net.init(3);
  net.set_training(false);
  Tensor x({1, 4, c.input_size, c.input_size});
  test::fill_uniform(x, 4, 0, 1);
  const Tensor& y = net.forward(x);
  ASSERT_EQ(y.shape(), (Shape{1, 1}));
  EXPECT_TRUE(test::all_finite(y));
  EXPECT_GT(y[0], 0.0f);
  EXPECT_LT(y[0], 1.0f);
  EXPECT_NEAR(1.0 / (1.0 + std::exp(-net.logits()[0])), y[0], 1e-6);
  EXPECT_THROW(net.forward(Tensor({1, 3, 112, 112})), ShapeError);
  EXPECT_THROW(net.backward(y), std::logic_error);  // inference mode
}

// Fused GroupNorm epilogues (norm + ReLU, norm + shortcut + ReLU) against the separate
// GroupNorm, ReLU and Add layers, on the whole network at a small width: scores in both
// modes, dL/dx and every parameter gradient of a training step. Both use the fast kernels,
// so only the wiring and the epilogue differ.
TEST(CullNet, FusedNormMatchesSeparateLayers) {
  CullNetConfig c;
  c.width = 0.125;  // stem GroupNorm (6, 8, 32, 32) runs the parallel kernel
  c.channels_per_group = 4;
  c.input_size = 64;
  CullNetResNet fused(c), plain(c);
  fused.init(7);
  plain.init(7);
  ungate_blocks(fused);
  ungate_blocks(plain);
  fused.set_fused_norm(true);
  plain.set_fused_norm(false);
  EXPECT_TRUE(fused.fused_norm());
  EXPECT_FALSE(plain.fused_norm());
  Tensor x({6, 4, 64, 64}), dy({6, 1});
  test::fill_uniform(x, 8, 0, 1);
  test::fill_uniform(dy, 9);
  for (bool training : {false, true}) {
    fused.set_training(training);
    plain.set_training(training);
    const Tensor& yf = fused.forward(x);
    const Tensor& yp = plain.forward(x);
    EXPECT_LE(test::max_relative_error(yf, yp), 1e-5) << "scores, training " << training;
    EXPECT_LE(test::max_relative_error(fused.logits(), plain.logits()), 1e-5);
  }
  // The logits' spread says the scores are not saturated, so dL/dx reaches every layer.
  EXPECT_GT(test::max_abs(fused.logits()), 1e-3f);
  const Tensor& dxf = fused.backward(dy);
  const Tensor& dxp = plain.backward(dy);
  EXPECT_GT(test::max_abs(dxp), 0.f);
  EXPECT_LE(test::max_relative_error(dxf, dxp), 1e-4) << "dL/dx";
  const std::vector<NamedTensor> tf = fused.collect(), tp = plain.collect();
  ASSERT_EQ(tf.size(), tp.size());
  for (size_t i = 0; i < tf.size(); ++i) {
    ASSERT_EQ(tf[i].name, tp[i].name);
    EXPECT_GT(test::max_abs(tp[i].param->grad), 0.f) << tp[i].name;
    EXPECT_LE(test::max_relative_error(tf[i].param->grad, tp[i].param->grad), 1e-4) << tf[i].name;
  }
  // A switch discards the forward: backward would otherwise run the other path's masks.
  fused.set_fused_norm(false);
  EXPECT_THROW(fused.backward(dy), std::logic_error);
}

TEST(CullNet, WithoutInputGradientTheParametersGetTheSameGradients) {
  CullNetConfig c;
  c.width = 0.0625;
  c.channels_per_group = 4;
  c.input_size = 32;
  CullNetResNet with(c), without(c);
  with.init(3);
  without.init(3);
  ungate_blocks(with);
  ungate_blocks(without);
  without.set_input_gradient(false);
  Tensor x({2, 4, 32, 32}), dy({2, 1});
  test::fill_uniform(x, 4, 0, 1);
  test::fill_uniform(dy, 5);
  with.forward(x);
  without.forward(x);
  EXPECT_EQ(with.backward(dy).numel(), x.numel());
  EXPECT_EQ(without.backward(dy).numel(), 0);
  const std::vector<NamedTensor> a = with.collect(), b = without.collect();
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i)
    EXPECT_LE(test::max_relative_error(a[i].param->grad, b[i].param->grad), 0) << a[i].name;
}

TEST(CullNet, OddInputSizeAndBatch) {
  CullNetConfig c;
  c.width = 0.0625;
  c.channels_per_group = 4;
  CullNetResNet net(c);
  Tensor x({3, 4, 50, 37});
  test::fill_uniform(x, 5);
  const Tensor& y = net.forward(x);
  ASSERT_EQ(y.shape(), (Shape{3, 1}));
  Tensor dy({3, 1});
  dy.fill(1);
  const Tensor& dx = net.backward(dy);
  EXPECT_EQ(dx.shape(), x.shape());
  EXPECT_TRUE(test::all_finite(dx));
}

}  // namespace
}  // namespace cullnet::nn::models
