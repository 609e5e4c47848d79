#include "nn/io/crc32.h"

#include <array>
#include <atomic>

namespace cullnet::nn {

namespace {

constexpr uint32_t kPolynomial = 0xEDB88320u;  // x^32 + x^26 + ... + 1, bit-reversed

std::atomic<bool> g_use_reference{false};

// kTables[0] is the classic byte table; kTables[k][b] is the CRC of byte b followed by k
// zero bytes, so eight table look-ups advance the CRC by eight bytes at once.
struct SliceTables {
  std::array<std::array<uint32_t, 256>, 8> t{};
  SliceTables() {
    for (uint32_t b = 0; b < 256; ++b) {
      uint32_t c = b;
      for (int k = 0; k < 8; ++k) c = (c & 1u) ? (c >> 1) ^ kPolynomial : c >> 1;
      t[0][b] = c;
    }
    for (uint32_t b = 0; b < 256; ++b)
      for (int k = 1; k < 8; ++k) t[k][b] = (t[k - 1][b] >> 8) ^ t[0][t[k - 1][b] & 0xFFu];
  }
};

const SliceTables& tables() {
  static const SliceTables tables;
  return tables;
}

}  // namespace

uint32_t crc32_update_reference(uint32_t crc, const void* data, size_t size) {
  const auto* p = static_cast<const uint8_t*>(data);
  uint32_t c = ~crc;
  for (size_t i = 0; i < size; ++i) {
    c ^= p[i];
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? (c >> 1) ^ kPolynomial : c >> 1;
  }
  return ~c;
}

uint32_t crc32_update(uint32_t crc, const void* data, size_t size) {
  if (g_use_reference.load(std::memory_order_relaxed))
    return crc32_update_reference(crc, data, size);
  const auto& t = tables().t;
  const auto* p = static_cast<const uint8_t*>(data);
  uint32_t c = ~crc;
  // Eight bytes per step; the 64-bit word is read little-endian byte by byte so the
  // result does not depend on the host's byte order or on alignment.
  while (size >= 8) {
    const uint32_t lo =
        c ^ (uint32_t{p[0]} | uint32_t{p[1]} << 8 | uint32_t{p[2]} << 16 | uint32_t{p[3]} << 24);
    const uint32_t hi =
        uint32_t{p[4]} | uint32_t{p[5]} << 8 | uint32_t{p[6]} << 16 | uint32_t{p[7]} << 24;
    c = t[7][lo & 0xFFu] ^ t[6][(lo >> 8) & 0xFFu] ^ t[5][(lo >> 16) & 0xFFu] ^ t[4][lo >> 24] ^
        t[3][hi & 0xFFu] ^ t[2][(hi >> 8) & 0xFFu] ^ t[1][(hi >> 16) & 0xFFu] ^ t[0][hi >> 24];
    p += 8;
    size -= 8;
  }
  while (size--) c = (c >> 8) ^ t[0][(c ^ *p++) & 0xFFu];
  return ~c;
}

void crc32_use_reference(bool on) {
  g_use_reference.store(on, std::memory_order_relaxed);
}
bool crc32_using_reference() {
  return g_use_reference.load(std::memory_order_relaxed);
}

}  // namespace cullnet::nn
