// The Darknet .weights reader on files the test writes itself in Darknet's layout: both
// header sizes, the backbone prefix (darknet53.conv.74), a prefix by count, truncated
// and malformed files.
#include "nn/models/darknet_weights.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "model_test_util.h"
#include "nn/io/tensor_file.h"

namespace cullnet::nn::models {
namespace {

KpnConfig tiny() {
  KpnConfig c;
  c.width = 0.0625;
  c.input_size = 32;
  return c;
}

// Darknet's file order for one conv: BN beta, gamma, mean, var (or bias), kernel.
std::vector<const Tensor*> darknet_order(DarknetConv& cv) {
  std::vector<const Tensor*> parts;
  if (BatchNorm2d* bn = cv.bn())
    parts = {&bn->bias.value, &bn->weight.value, &bn->running_mean, &bn->running_var};
  else
    parts = {&cv.conv().bias.value};
  parts.push_back(&cv.conv().weight.value);
  return parts;
}

// Writes the first `convs` convolutions of `net`, then cuts the file to `keep_bytes`
// (when >= 0). major * 10 + minor >= 2 gives the 20-byte header, else 16 bytes.
std::string write_darknet(const std::string& name, KeypointProposalNet& net, int convs,
                          int32_t major, int32_t minor, int64_t keep_bytes = -1) {
  std::string bytes;
  auto put = [&](const void* p, size_t n) { bytes.append(static_cast<const char*>(p), n); };
  const int32_t revision = 5;
  put(&major, 4);
  put(&minor, 4);
  put(&revision, 4);
  if (major * 10 + minor >= 2) {
    const int64_t seen = 32013312;
    put(&seen, 8);
  } else {
    const int32_t seen = 64000;
    put(&seen, 4);
  }
  const auto all = net.convs();
  for (int i = 0; i < convs; ++i)
    for (const Tensor* t : darknet_order(*all[i].second)) put(t->data(), t->numel() * 4);
  if (keep_bytes >= 0) bytes.resize(keep_bytes);
  const std::string path = test::temp_path(name);
  std::ofstream(path, std::ios::binary).write(bytes.data(), bytes.size());
  return path;
}

// Source network with distinct random values in every tensor (BN buffers too).
void randomise(KeypointProposalNet& net, uint32_t seed) {
  for (const NamedTensor& t : net.collect()) test::fill_uniform(*t.value, seed++, 0.1f, 2.0f);
}

// Expects the first `loaded` convs of dst equal to src's and the others untouched.
void expect_prefix(KeypointProposalNet& src, KeypointProposalNet& dst,
                   KeypointProposalNet& untouched, int loaded) {
  const auto s = src.convs(), d = dst.convs(), u = untouched.convs();
  for (size_t i = 0; i < d.size(); ++i) {
    const auto ps = darknet_order(*s[i].second), pd = darknet_order(*d[i].second),
               pu = darknet_order(*u[i].second);
    for (size_t j = 0; j < pd.size(); ++j) {
      const Tensor& want = static_cast<int>(i) < loaded ? *ps[j] : *pu[j];
      ASSERT_EQ(test::max_relative_error(*pd[j], want), 0.0)
          << "cfg layer " << d[i].first << " part " << j;
    }
  }
}

std::string load_error(const std::string& path, KeypointProposalNet& net, int max_convs) {
  try {
    load_darknet_weights(path, net, max_convs);
  } catch (const FormatError& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(DarknetWeights, WholeNetworkWithNewHeader) {
  KeypointProposalNet src(tiny()), dst(tiny()), fresh(tiny());
  randomise(src, 100);
  const std::string path = write_darknet("all.weights", src, 75, 0, 2);
  const DarknetLoadResult r = load_darknet_weights(path, dst);
  // Loading into a network already in inference mode refolds BatchNorm: same outputs.
  KeypointProposalNet dst_eval(tiny());
  dst_eval.set_training(false);
  load_darknet_weights(path, dst_eval);
  std::remove(path.c_str());
  {
    KeypointProposalNet& a = dst;
    a.set_training(false);
    Tensor x({1, 3, 32, 32});
    test::fill_uniform(x, 8);
    const Tensor ya = *a.forward(x)[2];
    const Tensor yb = *dst_eval.forward(x)[2];
    EXPECT_EQ(test::max_relative_error(yb, ya), 0.0);
    a.set_training(true);
  }
  EXPECT_EQ(r.header.bytes(), 20);
  EXPECT_EQ(r.header.seen, 32013312);
  EXPECT_EQ(r.header.revision, 5);
  EXPECT_EQ(r.convs_loaded, 75);
  EXPECT_EQ(r.last_layer, 105);
  EXPECT_EQ(r.trailing_bytes, 0);
  expect_prefix(src, dst, fresh, 75);
}

TEST(DarknetWeights, BackboneWithOldHeader) {
  // darknet53.conv.74's shape: the 52 backbone convs, cfg layers 0..74.
  KeypointProposalNet src(tiny()), dst(tiny()), fresh(tiny());
  randomise(src, 200);
  const std::string path = write_darknet("backbone.weights", src, 52, 0, 1);
  const DarknetLoadResult r = load_darknet_weights(path, dst);
  EXPECT_EQ(r.header.bytes(), 16);
  EXPECT_EQ(r.header.seen, 64000);
  EXPECT_EQ(r.convs_loaded, 52);
  EXPECT_EQ(r.last_layer, 73);  // the last backbone conv; 74 is its shortcut
  expect_prefix(src, dst, fresh, 52);

  // A prefix by count ignores the rest of the file.
  KeypointProposalNet dst10(tiny());
  const DarknetLoadResult r10 = load_darknet_weights(path, dst10, 10);
  EXPECT_EQ(r10.convs_loaded, 10);
  EXPECT_GT(r10.trailing_bytes, 0);
  expect_prefix(src, dst10, fresh, 10);

  // More convs than the file holds.
  KeypointProposalNet other(tiny());
  const std::string e = load_error(path, other, 60);
  EXPECT_NE(e.find("truncated in cfg layer 75"), std::string::npos) << e;
  EXPECT_NE(load_error(path, other, 76).find("76 conv layers requested"), std::string::npos);
  std::remove(path.c_str());
}

TEST(DarknetWeights, TruncatedAndMalformedFiles) {
  KeypointProposalNet src(tiny()), dst(tiny());
  randomise(src, 300);
  // Cut inside the 31st conv: every whole layer before it reads, then the error.
  int64_t bytes = 20;
  const auto convs = src.convs();
  for (int i = 0; i < 30; ++i)
    for (const Tensor* t : darknet_order(*convs[i].second)) bytes += t->numel() * 4;
  const std::string cut = write_darknet("cut.weights", src, 52, 0, 2, bytes + 6);
  std::string e = load_error(cut, dst, -1);
  EXPECT_NE(e.find(cut), std::string::npos) << e;
  EXPECT_NE(e.find("truncated in cfg layer " + std::to_string(convs[30].first) + " (conv 30)"),
            std::string::npos)
      << e;
  std::remove(cut.c_str());

  const std::string short_header = write_darknet("short.weights", src, 0, 0, 2, 15);
  e = load_error(short_header, dst, -1);
  EXPECT_NE(e.find("needs 20"), std::string::npos) << e;
  std::remove(short_header.c_str());

  const std::string tiny_file = write_darknet("tiny.weights", src, 0, 0, 2, 8);
  EXPECT_NE(load_error(tiny_file, dst, -1).find("shorter than a Darknet header"),
            std::string::npos);
  std::remove(tiny_file.c_str());

  const std::string transposed = write_darknet("transposed.weights", src, 1, 1001, 0);
  EXPECT_NE(load_error(transposed, dst, -1).find("not supported"), std::string::npos);
  std::remove(transposed.c_str());

  EXPECT_NE(load_error(test::temp_path("missing.weights"), dst, -1).find("cannot open"),
            std::string::npos);

  // An empty payload is zero layers, not an error; a bad count is.
  const std::string empty = write_darknet("empty.weights", src, 0, 0, 2);
  EXPECT_EQ(load_darknet_weights(empty, dst).convs_loaded, 0);
  std::remove(empty.c_str());
}

// Limit: a file larger than the network (its header and every conv layer) is refused
// from its size alone, and a prefix by count reads only what it needs. The 64 GiB file
// is sparse, so the test costs no disk; reading it would take minutes and the memory.
TEST(DarknetWeights, OversizedFileRefusedBeforeReading) {
  KeypointProposalNet src(tiny()), dst(tiny());
  randomise(src, 400);
  const std::string path = write_darknet("huge.weights", src, 75, 0, 2);
  std::filesystem::resize_file(path, uint64_t{64} << 30);
  const std::string e = load_error(path, dst, -1);
  EXPECT_NE(e.find("68719476736 bytes, more than the"), std::string::npos) << e;
  EXPECT_NE(e.find("75 conv layers and a header can hold"), std::string::npos) << e;
  const DarknetLoadResult r = load_darknet_weights(path, dst, 10);
  EXPECT_EQ(r.convs_loaded, 10);
  EXPECT_GT(r.trailing_bytes, int64_t{60} << 30);
  std::remove(path.c_str());
}

}  // namespace
}  // namespace cullnet::nn::models
