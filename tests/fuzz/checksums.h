// Recomputes both CRC-32s of a tensor file (weights_format.md §7) in place, so that the
// fuzzer's mutations reach the parser behind the checksums instead of stopping at them
// (tests/nn/tensor_file_test.cpp covers the checksum checks themselves).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "fuzz_util.h"
#include "nn/io/crc32.h"

namespace cullnet::fuzz {

inline void fix_checksums(std::vector<uint8_t>& b) {
  if (b.size() < 68) return;
  auto put = [&](size_t at, uint32_t v) {
    for (int i = 0; i < 4; ++i) b[at + i] = static_cast<uint8_t>(v >> (8 * i));
  };
  uint64_t d = 0;
  for (int i = 0; i < 8; ++i) d |= uint64_t{b[16 + i]} << (8 * i);
  if (d <= b.size() - 68) {
    uint32_t crc = nn::crc32_update(0, b.data(), 60);
    crc = nn::crc32_update(crc, b.data() + 64, d);
    put(60, crc);
  }
  put(b.size() - 4, nn::crc32_update(0, b.data(), b.size() - 4));
}

// The input with its checksums repaired, written to `name` in the scratch folder; returns
// the path.
inline std::string write_repaired(const uint8_t* data, size_t size, const std::string& name) {
  std::vector<uint8_t> bytes(data, data + size);
  fix_checksums(bytes);
  const std::string path = scratch() + "/" + name;
  write_file(path, bytes.data(), bytes.size());
  return path;
}

}  // namespace cullnet::fuzz
