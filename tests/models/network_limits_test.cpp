// load_network's limits on what a file's metadata may ask for (weights_format.md,
// "Limits on network metadata"): one test per limit, each refused before the network is
// built, and the parameter constants of the size check against the built networks.
#include <gtest/gtest.h>

#include <cstdio>
#include <string>

#include "model_test_util.h"
#include "nn/io/tensor_file.h"
#include "nn/models/network_file.h"

namespace cullnet::nn::models {
namespace {

int64_t floats_of(const std::vector<NamedTensor>& tensors) {
  int64_t n = 0;
  for (const NamedTensor& t : tensors) n += t.value->numel();
  return n;
}

// load_network's message for a file holding `metadata` and no tensors.
std::string load_error(const Metadata& metadata) {
  const std::string path = test::temp_path("limits.cnt");
  TensorFile f;
  f.metadata = metadata;
  save_tensor_file(path, f);
  std::string what = "(no exception)";
  try {
    load_network(path);
  } catch (const FormatError& e) {
    what = e.what();
  }
  std::remove(path.c_str());
  return what;
}

void expect_refused(const Metadata& good, const std::string& key, const std::string& value,
                    const std::string& message) {
  Metadata m = good;
  m[key] = value;
  const std::string e = load_error(m);
  EXPECT_NE(e.find(message), std::string::npos) << key << " = " << value << ": " << e;
}

TEST(NetworkLimits, KpnMetadata) {
  const Metadata good = kpn_metadata(KpnConfig{});
  expect_refused(good, "width", "4.5", "'width' = 4.5 exceeds the limit 4");
  expect_refused(good, "input_size", "4128", "'input_size' = 4128 exceeds the limit 4096");
  expect_refused(good, "keypoints", "1025", "'keypoints' = 1025 exceeds the limit 1024");
  expect_refused(good, "classes", "100000000000",
                 "'classes' = 100000000000 exceeds the limit 1024");
}

TEST(NetworkLimits, CullNetMetadata) {
  const Metadata good = cullnet_metadata(CullNetConfig{});
  expect_refused(good, "width", "1e300", "'width' = 1e+300 exceeds the limit 4");
  expect_refused(good, "input_size", "5000", "'input_size' = 5000 exceeds the limit 4096");
  expect_refused(good, "in_channels", "65", "'in_channels' = 65 exceeds the limit 64");
}

// A 100-byte file declaring a width-4 network would otherwise allocate ~4 GB of
// parameters before apply_weights found the tensors missing.
TEST(NetworkLimits, WidthMustMatchTheFileSize) {
  KpnConfig k;
  k.width = 4;
  std::string e = load_error(kpn_metadata(k));
  EXPECT_NE(e.find("'width' = 4 needs about"), std::string::npos) << e;
  EXPECT_NE(e.find("the file holds 0 floats"), std::string::npos) << e;
  CullNetConfig c;
  c.width = 2;
  e = load_error(cullnet_metadata(c));
  EXPECT_NE(e.find("'width' = 2 needs about"), std::string::npos) << e;
  // Small networks pass the size check and fail on their first missing tensor.
  k.width = 0.0625;
  e = load_error(kpn_metadata(k));
  EXPECT_NE(e.find("missing tensor"), std::string::npos) << e;
}

// The constants are the networks' float counts at width 1 (within 1%), and the check
// never refuses a complete file: at every width, the floats are at least half the
// width^2 estimate.
TEST(NetworkLimits, ParameterConstantsMatchTheNetworks) {
  {
    KeypointProposalNet net{KpnConfig{}};
    const double n = static_cast<double>(floats_of(net.collect()));
    EXPECT_NEAR(n / kKpnParamsAtWidth1, 1.0, 0.01) << n;
  }
  {
    CullNetResNet net{CullNetConfig{}};
    const double n = static_cast<double>(floats_of(net.collect()));
    EXPECT_NEAR(n / kCullNetParamsAtWidth1, 1.0, 0.01) << n;
  }
  for (double w : {0.03125, 0.0625, 0.25, 0.5, 0.75}) {
    KpnConfig k;
    k.width = w;
    KeypointProposalNet kpn(k);
    EXPECT_GE(static_cast<double>(floats_of(kpn.collect())), w * w * kKpnParamsAtWidth1 / 2) << w;
    CullNetConfig c;
    c.width = w;
    CullNetResNet cull(c);
    EXPECT_GE(static_cast<double>(floats_of(cull.collect())), w * w * kCullNetParamsAtWidth1 / 2)
        << w;
  }
}

}  // namespace
}  // namespace cullnet::nn::models
