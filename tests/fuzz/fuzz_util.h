// Helpers of the libFuzzer targets (tests/fuzz/fuzz_*.cpp): the loaders read files, so
// each input is written into a private folder first (tmpfs-backed where TMPDIR says).
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace cullnet::fuzz {

// One folder per process, made on first use and removed at exit.
inline const std::string& scratch() {
  static const std::string dir = [] {
    const char* tmp = std::getenv("TMPDIR");
    std::string templ = std::string(tmp && *tmp ? tmp : "/tmp") + "/cullnet_fuzz_XXXXXX";
    if (!::mkdtemp(templ.data())) throw std::runtime_error("fuzz: cannot make " + templ);
    static const std::string copy = templ;
    std::atexit([] {
      std::error_code ec;
      std::filesystem::remove_all(copy, ec);
    });
    return templ;
  }();
  return dir;
}

inline void write_file(const std::string& path, const uint8_t* data, size_t size) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  if (!out) throw std::runtime_error("fuzz: cannot write " + path);
}

inline void write_file(const std::string& path, const std::string& text) {
  write_file(path, reinterpret_cast<const uint8_t*>(text.data()), text.size());
}

// The input cut at NUL bytes (JSON and label text hold none): one part per file.
inline std::vector<std::string> split_at_nul(const uint8_t* data, size_t size) {
  std::vector<std::string> parts(1);
  for (size_t i = 0; i < size; ++i) {
    if (data[i] == 0)
      parts.emplace_back();
    else
      parts.back() += static_cast<char>(data[i]);
  }
  return parts;
}

// Loaders must name their input in every error: a message without `name` is a finding.
inline void expect_named(const std::exception& e, const std::string& name) {
  if (std::string(e.what()).find(name) != std::string::npos) return;
  std::fprintf(stderr, "error without the file name %s: %s\n", name.c_str(), e.what());
  std::abort();
}

}  // namespace cullnet::fuzz
