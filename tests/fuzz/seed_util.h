// Helpers of the seed generators (make_fuzz_seeds*.cpp): seeds go to
// <out_dir>/<target>/<name>; writers that only take a path write into <out_dir>/.scratch.
#pragma once

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

namespace cullnet::fuzz {

namespace fs = std::filesystem;

inline std::string out_dir;

inline std::string read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

inline void seed(const std::string& target, const std::string& name, const std::string& bytes) {
  fs::create_directories(out_dir + "/" + target);
  std::ofstream(out_dir + "/" + target + "/" + name, std::ios::binary) << bytes;
}

inline std::string scratch(const std::string& name) {
  return out_dir + "/.scratch/" + name;
}

// main() of a seed generator: `program OUT`, then `write` with out_dir = OUT.
inline int seed_main(int argc, char** argv, void (*write)()) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s OUT\n", argv[0]);
    return 2;
  }
  out_dir = argv[1];
  fs::create_directories(out_dir + "/.scratch");
  write();
  fs::remove_all(out_dir + "/.scratch");
  return 0;
}

}  // namespace cullnet::fuzz
