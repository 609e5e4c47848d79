// The pretrained networks shipped in models/pretrained/ (models/README.md, made by
// scripts/pretrain.sh): they must load, be the recipes' widths and input size, and start
// the one-object networks that scripts/accuracy.sh and the README's own-object example
// train (train-kpn / train-cull --init).
// A changed network layout, file format or recipe width fails it: retrain them then.
#include <gtest/gtest.h>

#include <filesystem>

#include "nn/models/network_file.h"

namespace cullnet::nn::models {
namespace {
namespace fs = std::filesystem;

const fs::path kDir = fs::path(CULLNET_SOURCE_DIR) / "models" / "pretrained";

TEST(PretrainedFiles, KpnStartsTheRecipesOneObjectKpn) {
  const std::string path = (kDir / "kpn.cnt").string();
  const LoadedNetwork file = load_network(path);
  ASSERT_TRUE(file.kpn != nullptr);
  EXPECT_EQ(file.kpn->config().width, 0.125);
  EXPECT_EQ(file.kpn->config().input_size, 160);
  EXPECT_EQ(file.kpn->config().classes, 3);  // horse, bunny, asteroid
  // scripts/accuracy.sh's KPN (input 160) and the README's own-object one (input 320), each
  // for one object.
  for (const int input_size : {160, 320}) {
    KpnConfig c;
    c.width = 0.125;
    c.input_size = input_size;
    KeypointProposalNet net(c);
    net.init(1);
    const KpnInitReport r = load_kpn_init(path, net);
    EXPECT_EQ(r.rows.size(), 6u) << input_size;  // the output convs: keypoint, confidence rows
    EXPECT_TRUE(r.kept.empty()) << input_size;
    EXPECT_EQ(r.copied + 6, static_cast<int>(net.collect().size())) << input_size;
  }
}

TEST(PretrainedFiles, CullNetStartsTheRecipesCullNet) {
  const std::string path = (kDir / "cullnet.cnt").string();
  const LoadedNetwork file = load_network(path);
  ASSERT_TRUE(file.cullnet != nullptr);
  EXPECT_EQ(file.cullnet->config().width, 0.125);
  CullNetConfig c;  // scripts/accuracy.sh's CullNet
  c.width = 0.125;
  CullNetResNet net(c);
  EXPECT_EQ(load_cullnet_init(path, net), static_cast<int>(net.collect().size()));
}

}  // namespace
}  // namespace cullnet::nn::models
