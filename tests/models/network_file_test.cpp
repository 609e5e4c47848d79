// Weights files that rebuild their network: save/load round trips of both networks,
// metadata errors, input checks of the file-level forward, and the `info` description.
#include "nn/models/network_file.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <memory>

#include "model_test_util.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_info.h"

namespace cullnet::nn::models {
namespace {

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "(no exception)";
}

bool contains(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

void expect_same_tensors(const std::vector<NamedTensor>& a, const std::vector<NamedTensor>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].name, b[i].name);
    ASSERT_EQ(a[i].value->shape(), b[i].value->shape()) << a[i].name;
    EXPECT_EQ(test::max_relative_error(*a[i].value, *b[i].value), 0.0) << a[i].name;
  }
}

TEST(NetworkFile, KpnRoundTrip) {
  KpnConfig c;
  c.width = 0.0625;
  c.input_size = 64;
  c.keypoints = 8;
  c.classes = 2;
  KeypointProposalNet net(c);
  net.init(7);
  // Non-default running statistics must survive too.
  for (const NamedTensor& t : net.collect())
    if (!t.param) test::fill_uniform(*t.value, 11, 0.5f, 1.5f);
  const std::string path = test::temp_path("kpn.cnt");
  save_network(path, net, {{"note", "round trip"}});
  LoadedNetwork loaded = load_network(path);
  std::remove(path.c_str());
  ASSERT_TRUE(loaded.kpn);
  EXPECT_FALSE(loaded.kpn->training());
  EXPECT_EQ(loaded.metadata.at("note"), "round trip");
  EXPECT_EQ(loaded.metadata.at("width"), "0.0625");
  EXPECT_EQ(loaded.kpn->config().keypoints, 8);
  EXPECT_EQ(loaded.kpn->config().output_channels(), 19);
  expect_same_tensors(net.collect(), loaded.collect());

  net.set_training(false);
  Tensor x(loaded.input_shape(2));
  test::fill_uniform(x, 3);
  const auto a = net.forward(x);
  const auto b = loaded.forward(x, "x");
  ASSERT_EQ(b.size(), 3u);
  EXPECT_EQ(b[0].first, "output.s32");
  for (int k = 0; k < 3; ++k) EXPECT_EQ(test::max_relative_error(*a[k], *b[k].second), 0.0);
}

TEST(NetworkFile, CullNetRoundTrip) {
  CullNetConfig c;
  c.width = 0.125;
  c.input_size = 48;
  c.channels_per_group = 4;
  CullNetResNet net(c);
  net.init(9);
  const std::string path = test::temp_path("cullnet.cnt");
  save_network(path, net);
  LoadedNetwork loaded = load_network(path);
  std::remove(path.c_str());
  ASSERT_TRUE(loaded.cullnet);
  EXPECT_EQ(loaded.arch(), kCullNetArch);
  EXPECT_EQ(loaded.cullnet->config().channels_per_group, 4);
  expect_same_tensors(net.collect(), loaded.collect());
  net.set_training(false);
  Tensor x(loaded.input_shape(2));
  test::fill_uniform(x, 3);
  const Tensor& a = net.forward(x);
  const auto b = loaded.forward(x, "x");
  EXPECT_EQ(test::max_relative_error(a, *b[0].second), 0.0);
  EXPECT_EQ(b[1].first, "logit");

  // Wrong channel count or size: the error names both shapes.
  const std::string e = error_of([&] { loaded.forward(Tensor({1, 3, 48, 48}), "in.cnt"); });
  EXPECT_TRUE(contains(e, "in.cnt") && contains(e, "(1, 4, 48, 48)") &&
              contains(e, "(1, 3, 48, 48)"))
      << e;
  EXPECT_THROW(loaded.forward(Tensor({1, 4, 64, 64}), "x"), ShapeError);
  EXPECT_THROW(loaded.forward(Tensor({4, 48, 48}), "x"), ShapeError);
}

TEST(NetworkFile, MetadataErrors) {
  const Metadata good = kpn_metadata(KpnConfig{});
  EXPECT_EQ(kpn_config_from_metadata(good, "f").input_size, 416);
  auto broken = [&](const std::string& key, const std::string* value) {
    Metadata m = good;
    if (value)
      m[key] = *value;
    else
      m.erase(key);
    return error_of([&] { kpn_config_from_metadata(m, "w.cnt"); });
  };
  const std::string abc = "abc", hundred = "100", other = "resnet", half = "0.5x";
  EXPECT_TRUE(contains(broken("keypoints", nullptr), "'keypoints' is missing"));
  EXPECT_TRUE(contains(broken("classes", &abc), "'abc' is not an integer"));
  EXPECT_TRUE(contains(broken("width", &half), "not a number"));
  EXPECT_TRUE(contains(broken("input_size", &hundred), "multiple of 32"));
  EXPECT_TRUE(contains(broken("arch", &other), "w.cnt: arch 'resnet'"));
  EXPECT_THROW(cullnet_config_from_metadata(good, "w.cnt"), FormatError);
  // The centre offset's decoding: absent (files before the key) is the paper's sigmoid.
  EXPECT_EQ(good.count("centre_offset"), 0u);
  EXPECT_TRUE(kpn_config_from_metadata(good, "f").sigmoid_centre);
  KpnConfig linear;
  linear.sigmoid_centre = false;
  EXPECT_EQ(kpn_metadata(linear).at("centre_offset"), "linear");
  EXPECT_FALSE(kpn_config_from_metadata(kpn_metadata(linear), "f").sigmoid_centre);
  const std::string sig = "sigmoid", tanh_name = "tanh";
  EXPECT_TRUE(kpn_config_from_metadata(
                  [&] {
                    Metadata m = good;
                    m["centre_offset"] = sig;
                    return m;
                  }(),
                  "f")
                  .sigmoid_centre);
  EXPECT_TRUE(contains(broken("centre_offset", &tanh_name), "'centre_offset' = 'tanh'"));

  // A file of another kind: load_network names the file and the arch.
  const std::string path = test::temp_path("unknown_arch.cnt");
  TensorFile f;
  f.metadata = {{"arch", "vgg16"}};
  save_tensor_file(path, f);
  const std::string e = error_of([&] { load_network(path); });
  std::remove(path.c_str());
  EXPECT_TRUE(contains(e, path) && contains(e, "unknown arch 'vgg16'")) << e;
  EXPECT_THROW(load_network(test::temp_path("does_not_exist.cnt")), FormatError);
  f.metadata.clear();
  save_tensor_file(path, f);
  const std::string no_arch = error_of([&] { load_network(path); });
  std::remove(path.c_str());
  EXPECT_TRUE(contains(no_arch, "not a network weights file")) << no_arch;

  KeypointProposalNet net(kpn_config_from_metadata({{"arch", kKpnArch},
                                                    {"width", "0.03125"},
                                                    {"input_size", "32"},
                                                    {"keypoints", "1"},
                                                    {"classes", "0"}},
                                                   "f"));
  EXPECT_THROW(save_network(test::temp_path("x.cnt"), net, {{"arch", "other"}}),
               std::invalid_argument);
}

TEST(NetworkFile, BackboneIntoAnotherHead) {
  KpnConfig c;
  c.width = 0.0625;
  c.input_size = 64;
  KeypointProposalNet src(c);
  src.init(21);
  const std::string path = test::temp_path("backbone.cnt");
  save_network(path, src);
  c.keypoints = 4;
  c.classes = 3;
  KeypointProposalNet dst(c);
  dst.init(22);
  EXPECT_EQ(load_kpn_backbone(path, dst), 52 * 5);
  const auto a = src.collect(), b = dst.collect();
  for (size_t i = 0; i < b.size(); ++i) {
    const bool backbone = std::stoi(b[i].name.substr(7)) <= 74;
    if (backbone) {
      EXPECT_EQ(test::max_relative_error(*b[i].value, *a[i].value), 0.0) << b[i].name;
    } else if (b[i].value->shape() == a[i].value->shape() &&
               b[i].name.find("conv.weight") != std::string::npos) {  // head: dst's own init
      EXPECT_GT(test::max_relative_error(*b[i].value, *a[i].value), 0.0) << b[i].name;
    }
  }
  c.width = 0.125;  // another width: shapes differ
  KeypointProposalNet wide(c);
  const std::string e = error_of([&] { load_kpn_backbone(path, wide); });
  std::remove(path.c_str());
  EXPECT_TRUE(contains(e, "'layers.0.conv.weight' has shape (2, 3, 3, 3)")) << e;
}

// Small networks for the --init tests.
KpnConfig small_kpn(double width = 0.0625) {
  KpnConfig c;
  c.width = width;
  c.input_size = 64;
  return c;
}
CullNetConfig small_cullnet(double width = 0.125) {
  CullNetConfig c;
  c.width = width;
  c.input_size = 48;
  c.channels_per_group = 4;
  return c;
}

TEST(NetworkFile, KpnInitCopiesEveryTensorOfTheSameShape) {
  KpnConfig c = small_kpn();
  KeypointProposalNet src(c);
  src.init(31);
  const std::string path = test::temp_path("kpn_init.cnt");
  save_network(path, src);
  c.classes = 3;  // pretrained on one object, started on three: the class outputs differ
  KeypointProposalNet dst(c);
  dst.init(32);
  std::vector<Tensor> before;
  for (const NamedTensor& t : dst.collect()) before.push_back(*t.value);
  const KpnInitReport r = load_kpn_init(path, dst);
  const auto a = src.collect(), b = dst.collect();
  ASSERT_EQ(a.size(), b.size());
  const int64_t kept_rows = 2 * c.keypoints + 1;  // keypoints and confidence
  int differing = 0;
  for (size_t i = 0; i < b.size(); ++i) {
    if (b[i].value->shape() == a[i].value->shape()) {
      EXPECT_EQ(test::max_relative_error(*b[i].value, *a[i].value), 0.0) << b[i].name;
      continue;
    }
    // An output conv: rows 0..2n from the file, the class rows dst's own, and reported.
    ++differing;
    EXPECT_NE(std::find(r.rows.begin(), r.rows.end(), b[i].name), r.rows.end()) << b[i].name;
    const int64_t row = b[i].value->numel() / b[i].value->dim(0);
    for (int64_t j = 0; j < b[i].value->numel(); ++j) {
      const float expected = j < kept_rows * row ? (*a[i].value)[j] : before[i][j];
      ASSERT_EQ((*b[i].value)[j], expected) << b[i].name << " [" << j << "]";
    }
  }
  EXPECT_EQ(differing, 6);  // weight and bias of the three output convs
  EXPECT_EQ(static_cast<int>(r.rows.size()), differing);
  EXPECT_TRUE(r.kept.empty());
  EXPECT_EQ(r.copied + differing, static_cast<int>(b.size()));

  c.keypoints = 4;  // other keypoints: the output rows mean other things, none is copied
  c.classes = 1;
  KeypointProposalNet other(c);
  other.init(34);
  const KpnInitReport ro = load_kpn_init(path, other);
  EXPECT_TRUE(ro.rows.empty());
  EXPECT_EQ(ro.kept.size(), 6u);
  c.keypoints = 9;
  c.classes = 3;

  c.width = 0.125;  // another width: the backbone does not fit, nothing is written
  KeypointProposalNet wide(c);
  wide.init(33);
  const Tensor first = *wide.collect()[0].value;
  const std::string e = error_of([&] { load_kpn_init(path, wide); });
  EXPECT_TRUE(contains(e, path)) << e;
  EXPECT_TRUE(contains(e, "'layers.0.conv.weight' has shape (2, 3, 3, 3)")) << e;
  EXPECT_EQ(test::max_relative_error(*wide.collect()[0].value, first), 0.0);

  CullNetResNet cull(small_cullnet());
  save_network(path, cull);
  const std::string not_kpn = error_of([&] { load_kpn_init(path, dst); });
  std::remove(path.c_str());
  EXPECT_TRUE(contains(not_kpn, "arch '" + kCullNetArch + "', expected '" + kKpnArch)) << not_kpn;
}

TEST(NetworkFile, CullNetInitCopiesTheWholeNetwork) {
  CullNetResNet src(small_cullnet());
  src.init(41);
  const std::string path = test::temp_path("cull_init.cnt");
  save_network(path, src);
  CullNetResNet dst(small_cullnet());
  dst.init(42);
  EXPECT_EQ(load_cullnet_init(path, dst), static_cast<int>(dst.collect().size()));
  expect_same_tensors(src.collect(), dst.collect());

  CullNetResNet wide(small_cullnet(0.25));
  const std::string e = error_of([&] { load_cullnet_init(path, wide); });
  EXPECT_TRUE(contains(e, path)) << e;
  EXPECT_TRUE(contains(e, "shape")) << e;

  KeypointProposalNet kpn(small_kpn());
  save_network(path, kpn);
  const std::string not_cull = error_of([&] { load_cullnet_init(path, dst); });
  std::remove(path.c_str());
  EXPECT_TRUE(contains(not_cull, "arch '" + kKpnArch + "', expected '" + kCullNetArch)) << not_cull;
}

TEST(NetworkFile, FormatDoubleRoundTrips) {
  for (double v : {1.0, 0.0625, 0.1, 0.25, 1.0 / 3.0, 1e-7}) {
    const std::string s = format_double(v);
    EXPECT_EQ(std::strtod(s.c_str(), nullptr), v) << s;
  }
  EXPECT_EQ(format_double(0.125), "0.125");
  EXPECT_EQ(format_double(1.0), "1");
}

TEST(NetworkInfo, DescribesBothNetworks) {
  const std::string path = test::temp_path("info.cnt");
  KpnConfig k;
  k.width = 0.125;
  k.input_size = 96;
  KeypointProposalNet kpn(k);
  save_network(path, kpn);
  LoadedNetwork a = load_network(path);
  const std::string da = describe_network(a);
  EXPECT_TRUE(contains(da, "architecture: kpn-darknet53")) << da;
  EXPECT_TRUE(contains(da, "width = 0.125")) << da;
  EXPECT_TRUE(contains(da, "(1, 20, 3, 3) (1, 20, 6, 6) (1, 20, 12, 12)")) << da;
  char expected[64];
  std::snprintf(expected, sizeof expected, "%.3f MFLOP", kpn.flops(1) * 1e-6);
  EXPECT_TRUE(contains(da, expected)) << da;

  std::remove(path.c_str());
  LoadedNetwork b;  // full width: described without a 94 MB file round trip
  b.cullnet = std::make_unique<CullNetResNet>(CullNetConfig{});
  b.metadata = b.cullnet->metadata();
  const std::string db = describe_network(b);
  EXPECT_TRUE(contains(db, "parameters: 23,513,217")) << db;
  EXPECT_TRUE(contains(db, "2.171 GFLOP")) << db;
  EXPECT_TRUE(contains(db, "channels_per_group = 32")) << db;
}

}  // namespace
}  // namespace cullnet::nn::models
