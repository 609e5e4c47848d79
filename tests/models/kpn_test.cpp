// KeypointProposalNet: configuration, cfg-order names, shapes, FLOPs and parameter counts
// (reference figures from make_golden.py's PyTorch build of yolov3.cfg), and one forward
// of the full-width network. Numerical correctness is golden_test.cpp's job.
#include "nn/models/kpn.h"

#include <gtest/gtest.h>

#include <set>

#include "model_test_util.h"

namespace cullnet::nn::models {
namespace {

KpnConfig small(int64_t size = 64) {
  KpnConfig c;
  c.width = 0.0625;
  c.input_size = size;
  return c;
}

TEST(KpnConfig, RejectsBadValues) {
  KpnConfig c;
  c.input_size = 100;
  EXPECT_THROW(
      {
        try {
          c.validate();
        } catch (const std::invalid_argument& e) {
          EXPECT_NE(std::string(e.what()).find("100"), std::string::npos) << e.what();
          throw;
        }
      },
      std::invalid_argument);
  c = KpnConfig{};
  c.width = 0;
  EXPECT_THROW(c.validate(), std::invalid_argument);
  c = KpnConfig{};
  c.keypoints = 0;
  EXPECT_THROW(KeypointProposalNet{c}, std::invalid_argument);
}

TEST(KpnConfig, ChannelRounding) {
  KpnConfig c;
  c.width = 0.125;
  EXPECT_EQ(c.channels(32), 4);
  EXPECT_EQ(c.channels(1024), 128);
  c.width = 0.3;
  EXPECT_EQ(c.channels(32), 10);  // 9.6 rounds to 10
  c.width = 0.01;
  EXPECT_EQ(c.channels(32), 1);                  // never below 1
  EXPECT_EQ(KpnConfig{}.output_channels(), 20);  // 2 * 9 + 1 + 1
}

TEST(Kpn, ConvsAndNamesFollowCfgOrder) {
  KeypointProposalNet net(small());
  const auto convs = net.convs();
  ASSERT_EQ(convs.size(), 75u);
  int backbone = 0;
  for (const auto& [i, cv] : convs) backbone += i <= 74;
  EXPECT_EQ(backbone, KeypointProposalNet::kBackboneConvs);
  EXPECT_EQ(convs.front().first, 0);
  EXPECT_EQ(convs.back().first, 105);
  std::set<int> indices;
  for (const auto& [i, cv] : convs) indices.insert(i);
  // Shortcuts, routes, upsamples and yolo layers hold no conv.
  for (int i : {4, 8, 11, 36, 61, 74, 82, 83, 85, 86, 94, 95, 97, 98, 106})
    EXPECT_EQ(indices.count(i), 0u) << i;
  for (const auto& [i, cv] : convs) {
    const bool output = i == 81 || i == 93 || i == 105;
    EXPECT_EQ(cv->batch_normalize(), !output) << i;
    EXPECT_EQ(cv->conv().options().out_channels, output ? 20 : cv->conv().options().out_channels);
  }

  std::set<std::string> names;
  for (const NamedTensor& t : net.collect()) names.insert(t.name);
  EXPECT_EQ(names.size(), 72u * 5 + 3 * 2);  // BN convs: weight + 4 BN tensors; outputs: w, b
  for (const char* n : {"layers.0.conv.weight", "layers.0.bn.weight", "layers.0.bn.bias",
                        "layers.0.bn.running_mean", "layers.0.bn.running_var",
                        "layers.74.conv.weight" /* absent: 74 is a shortcut */})
    EXPECT_EQ(names.count(n), std::string(n) != "layers.74.conv.weight") << n;
  for (int i : {81, 93, 105}) {
    EXPECT_EQ(names.count("layers." + std::to_string(i) + ".conv.bias"), 1u);
    EXPECT_EQ(names.count("layers." + std::to_string(i) + ".bn.weight"), 0u);
  }
  EXPECT_EQ(names.count("layers.1.conv.bias"), 0u);  // BN convs have no bias
}

TEST(Kpn, OutputShapesAndBadInput) {
  KeypointProposalNet net(small());
  net.set_training(false);
  Tensor x({2, 3, 64, 96});  // any multiple of 32, not only the configured size
  test::fill_uniform(x, 1);
  const auto out = net.forward(x);
  EXPECT_EQ(out[0]->shape(), (Shape{2, 20, 2, 3}));
  EXPECT_EQ(out[1]->shape(), (Shape{2, 20, 4, 6}));
  EXPECT_EQ(out[2]->shape(), (Shape{2, 20, 8, 12}));
  for (const Tensor* t : out) EXPECT_TRUE(test::all_finite(*t));
  EXPECT_THROW(net.forward(Tensor({1, 4, 64, 64})), ShapeError);
  EXPECT_THROW(net.forward(Tensor({1, 3, 70, 64})), ShapeError);
  EXPECT_THROW(net.backward(*out[0], *out[1], *out[2]), std::logic_error);  // inference mode
}

TEST(Kpn, WithoutInputGradientTheParametersGetTheSameGradients) {
  KeypointProposalNet with(small()), without(small());
  with.init(3);
  without.init(3);
  without.set_input_gradient(false);
  Tensor x({1, 3, 64, 64});
  test::fill_uniform(x, 2);
  const auto out = with.forward(x);
  without.forward(x);
  std::array<Tensor, 3> d;
  for (int k = 0; k < 3; ++k) {
    d[k] = Tensor(out[k]->shape());
    test::fill_uniform(d[k], 10 + k);
  }
  EXPECT_EQ(with.backward(d[0], d[1], d[2]).numel(), x.numel());
  EXPECT_EQ(without.backward(d[0], d[1], d[2]).numel(), 0);
  const auto a = with.collect(), b = without.collect();
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    if (a[i].param) {
      EXPECT_LE(test::max_relative_error(a[i].param->grad, b[i].param->grad), 0) << a[i].name;
    }
  }
}

TEST(Kpn, InitIsSeeded) {
  KeypointProposalNet a(small()), b(small());
  a.init(5);
  b.init(5);
  const auto ta = a.collect(), tb = b.collect();
  EXPECT_EQ(test::max_relative_error(*ta[0].value, *tb[0].value), 0.0);
  b.init(6);
  EXPECT_GT(test::max_relative_error(*ta[0].value, *tb[0].value), 0.1);
}

// Width 1.0 with 255 outputs (n = 9, c = 236, as YOLOv3's 3 x 85 on COCO): the issue's
// 65.86 GFLOP at 416 and the exact parameter count of make_golden.py's PyTorch build of
// yolov3.cfg; then one forward (shapes, finite, not all zero), at 160x160 to keep the
// suite fast (64x64 under the sanitizers; bench/networks.cpp times 416).
TEST(Kpn, FullWidth) {
  KpnConfig c;
  c.classes = 236;
  KeypointProposalNet net(c);
  EXPECT_NEAR(net.flops(1) * 1e-9, 65.8641, 5e-4);
  EXPECT_NEAR(net.flops(2) / net.flops(1), 2.0, 1e-12);
  EXPECT_EQ(net.parameter_count(), 61949149);

  net.init(1);
  net.set_training(false);
  const int64_t s = test::sanitized() ? 64 : 160;
  Tensor x({1, 3, s, s});
  test::fill_uniform(x, 2, 0, 1);
  const auto out = net.forward(x);
  EXPECT_EQ(out[0]->shape(), (Shape{1, 255, s / 32, s / 32}));
  EXPECT_EQ(out[1]->shape(), (Shape{1, 255, s / 16, s / 16}));
  EXPECT_EQ(out[2]->shape(), (Shape{1, 255, s / 8, s / 8}));
  for (const Tensor* t : out) {
    EXPECT_TRUE(test::all_finite(*t));
    EXPECT_GT(test::max_abs(*t), 0.0f);
  }
}

TEST(Kpn, FullWidthWith32Outputs) {
  KpnConfig c;
  c.classes = 13;  // 2 * 9 + 1 + 13 = 32
  KeypointProposalNet net(c);
  EXPECT_NEAR(net.flops(1) * 1e-9, 65.3238, 5e-4);
  EXPECT_EQ(net.parameter_count(), 61548864);
}

}  // namespace
}  // namespace cullnet::nn::models
