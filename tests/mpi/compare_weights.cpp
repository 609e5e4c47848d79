// mpi_compare_weights A.cnt B.cnt TOLERANCE [SKIP]: compares two tensor files tensor by
// tensor (same names and shapes, each value |a - b| <= TOLERANCE * max(1, |a|)), skipping
// names that contain SKIP (e.g. "running_": BatchNorm statistics, which are per rank).
// Prints the largest difference; exit status 1 on a mismatch, 2 on bad arguments.
#include <cmath>
#include <cstdio>
#include <exception>
#include <string>

#include "nn/io/tensor_file.h"

int main(int argc, char** argv) {
  if (argc < 4 || argc > 5) {
    std::fprintf(stderr, "usage: mpi_compare_weights A.cnt B.cnt TOLERANCE [SKIP]\n");
    return 2;
  }
  try {
    const std::string pa = argv[1], pb = argv[2], skip = argc == 5 ? argv[4] : "";
    const double tol = std::stod(argv[3]);
    const cullnet::nn::TensorFile a = cullnet::nn::load_tensor_file(pa);
    const cullnet::nn::TensorFile b = cullnet::nn::load_tensor_file(pb);
    double worst = 0;
    std::string worst_name;
    int compared = 0, skipped = 0;
    bool ok = a.tensors.size() == b.tensors.size();
    if (!ok)
      std::fprintf(stderr, "%zu tensors in %s, %zu in %s\n", a.tensors.size(), pa.c_str(),
                   b.tensors.size(), pb.c_str());
    for (const auto& [name, ta] : a.tensors) {
      if (!skip.empty() && name.find(skip) != std::string::npos) {
        ++skipped;
        continue;
      }
      const cullnet::nn::Tensor* tb = b.find(name);
      if (tb == nullptr || tb->shape() != ta.shape()) {
        std::fprintf(stderr, "tensor '%s' missing or of another shape in %s\n", name.c_str(),
                     pb.c_str());
        ok = false;
        continue;
      }
      ++compared;
      for (int64_t i = 0; i < ta.numel(); ++i) {
        const double d = std::fabs(static_cast<double>(ta[i]) - (*tb)[i]) /
                         std::fmax(1.0, std::fabs(static_cast<double>(ta[i])));
        if (!(d <= worst)) {  // also catches NaN
          worst = std::isnan(d) ? INFINITY : d;
          worst_name = name + "[" + std::to_string(i) + "]";
        }
      }
    }
    std::printf(
        "mpi_compare_weights: %d tensors compared, %d skipped; largest difference %.3g%s%s\n",
        compared, skipped, worst, worst_name.empty() ? "" : " at ", worst_name.c_str());
    if (compared == 0) ok = false;
    if (!(worst <= tol)) {
      std::printf("mpi_compare_weights: above the tolerance %.3g\n", tol);
      ok = false;
    }
    return ok ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "mpi_compare_weights: error: %s\n", e.what());
    return 2;
  }
}
