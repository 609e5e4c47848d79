// cullnet_example: estimate the pose of an object in images from a C++ program, using
// only the installed cullnet headers and libraries (find_package(cullnet)).
//
//   cullnet_example KPN.cnt CULLNET.cnt MESH fx,fy,cx,cy IMAGE...
//       prints the best pose and the ranked hypotheses of each image;
//   cullnet_example --self-test
//       builds two tiny random-weight networks and a box mesh in a scratch folder, runs
//       the estimator on a synthetic image from two threads (one estimator each), and
//       checks that both give the same, well-formed answer.
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "nn/models/cullnet_resnet.h"
#include "nn/models/kpn.h"
#include "nn/models/network_file.h"
#include "pipeline/pose_estimator.h"
#include "render/image.h"

namespace {

void print(const std::string& name, const cullnet::pipeline::PoseEstimate& e) {
  std::printf(
      "%s: %zu hypotheses (%.1f ms: KPN %.1f, EPnP %.2f, masks %.2f, patches %.2f, "
      "CullNet %.1f)\n",
      name.c_str(), e.hypotheses.size(), e.timings.total, e.timings.kpn, e.timings.epnp,
      e.timings.masks, e.timings.patches, e.timings.cullnet);
  for (size_t i = 0; i < e.hypotheses.size(); ++i) {
    const auto& h = e.hypotheses[i];
    std::printf("  #%zu %s kpn %.3f cullnet %.3f t = (%.4f, %.4f, %.4f) m\n", i,
                h.valid ? "ok  " : "fail", h.kpn_confidence, h.cullnet_confidence, h.pose.t.x(),
                h.pose.t.y(), h.pose.t.z());
  }
}

// A box mesh as an ASCII PLY file (any format assimp reads would do).
void write_box_ply(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  if (f == nullptr) throw std::runtime_error("cannot write " + path);
  std::fprintf(f,
               "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
               "property float z\nelement face 12\nproperty list uchar int vertex_indices\n"
               "end_header\n");
  for (int j = 0; j < 8; ++j)
    std::fprintf(f, "%g %g %g\n", j & 4 ? 0.05 : -0.05, j & 2 ? 0.04 : -0.04, j & 1 ? 0.03 : -0.03);
  const int faces[12][3] = {{0, 1, 3}, {0, 3, 2}, {4, 6, 7}, {4, 7, 5}, {0, 4, 5}, {0, 5, 1},
                            {2, 3, 7}, {2, 7, 6}, {0, 2, 6}, {0, 6, 4}, {1, 5, 7}, {1, 7, 3}};
  for (const auto& t : faces) std::fprintf(f, "3 %d %d %d\n", t[0], t[1], t[2]);
  std::fclose(f);
}

int self_test() {
  namespace fs = std::filesystem;
  const fs::path dir =
      fs::temp_directory_path() / ("cullnet_example_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const std::string kpn = (dir / "kpn.cnt").string(), cull = (dir / "cull.cnt").string(),
                    mesh = (dir / "box.ply").string();
  {
    cullnet::nn::models::KpnConfig kc;
    kc.input_size = 64, kc.width = 0.0625;
    cullnet::nn::models::KeypointProposalNet net(kc);
    net.init(1);
    cullnet::nn::models::save_network(kpn, net);
    cullnet::nn::models::CullNetConfig cc;
    cc.width = 0.0625, cc.input_size = 64;
    cullnet::nn::models::CullNetResNet cn(cc);
    cn.init(2);
    cullnet::nn::models::save_network(cull, cn);
  }
  write_box_ply(mesh);
  cullnet::render::Image image(128, 96, 3);
  for (size_t i = 0; i < image.data.size(); ++i) image.data[i] = static_cast<uint8_t>(i * 7 % 251);
  const cullnet::pose::Intrinsics K{100, 100, 64, 48};

  std::vector<cullnet::pipeline::PoseEstimate> results(2);
  std::vector<std::thread> threads;
  for (int t = 0; t < 2; ++t)
    threads.emplace_back([&, t] {
      cullnet::pipeline::PoseEstimator estimator(kpn, cull, mesh);
      results[static_cast<size_t>(t)] = estimator.estimate(image, K);
    });
  for (auto& th : threads) th.join();
  fs::remove_all(dir);
  print("self-test", results[0]);
  const auto &a = results[0], &b = results[1];
  bool ok = a.hypotheses.size() == 6 && b.hypotheses.size() == a.hypotheses.size();
  for (size_t i = 0; ok && i < a.hypotheses.size(); ++i) {
    ok = a.hypotheses[i].kpn_confidence == b.hypotheses[i].kpn_confidence &&
         (a.hypotheses[i].pose.t - b.hypotheses[i].pose.t).norm() == 0;
    ok = ok && a.hypotheses[i].kpn_confidence >= 0 && a.hypotheses[i].kpn_confidence <= 1;
  }
  std::printf("self-test %s\n", ok ? "passed" : "FAILED");
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc == 2 && std::string(argv[1]) == "--self-test") return self_test();
    if (argc < 6) {
      std::fprintf(stderr,
                   "usage: %s KPN.cnt CULLNET.cnt MESH fx,fy,cx,cy IMAGE...\n"
                   "       %s --self-test\n",
                   argv[0], argv[0]);
      return 2;
    }
    cullnet::pipeline::PoseEstimator estimator(argv[1], argv[2], argv[3]);
    const cullnet::pose::Intrinsics K = cullnet::pipeline::parse_intrinsics(argv[4]);
    for (int i = 5; i < argc; ++i)
      print(argv[i], estimator.estimate(cullnet::render::load_image(argv[i]), K));
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cullnet_example: %s\n", e.what());
    return 1;
  }
}
