#include "nn/io/crc32.h"

#include <gtest/gtest.h>

#include <cstring>
#include <random>
#include <vector>

namespace cullnet::nn {
namespace {

// Restores the runtime switch whatever the test does.
struct ReferenceSwitch {
  bool saved = crc32_using_reference();
  ~ReferenceSwitch() { crc32_use_reference(saved); }
};

TEST(Crc32, CheckValueOfTheStandardCatalogue) {
  // CRC-32/ISO-HDLC check value (also zlib.crc32(b"123456789")).
  const char* s = "123456789";
  EXPECT_EQ(crc32_update_reference(0, s, 9), 0xCBF43926u);
  EXPECT_EQ(crc32_update(0, s, 9), 0xCBF43926u);
  EXPECT_EQ(crc32_update(0, nullptr, 0), 0u);
  // zlib.crc32(b"The quick brown fox jumps over the lazy dog") == 0x414FA339
  const char* fox = "The quick brown fox jumps over the lazy dog";
  EXPECT_EQ(crc32_update(0, fox, std::strlen(fox)), 0x414FA339u);
}

TEST(Crc32, FastPathMatchesReferenceOnEveryLengthAndSplit) {
  std::mt19937 rng(7);
  std::vector<uint8_t> bytes(300);
  for (uint8_t& b : bytes) b = static_cast<uint8_t>(rng());
  for (size_t n = 0; n <= bytes.size(); ++n) {
    // Offsets 0..7 exercise every alignment of the eight-byte steps.
    const size_t start = n % 8;
    if (start + n > bytes.size()) continue;
    const uint32_t want = crc32_update_reference(0, bytes.data() + start, n);
    ASSERT_EQ(crc32_update(0, bytes.data() + start, n), want) << "length " << n;
    const size_t cut = n / 3;
    const uint32_t split = crc32_update(crc32_update(0, bytes.data() + start, cut),
                                        bytes.data() + start + cut, n - cut);
    ASSERT_EQ(split, want) << "length " << n << " split at " << cut;
  }
}

TEST(Crc32, SwitchRoutesThroughReference) {
  ReferenceSwitch restore;
  std::vector<uint8_t> bytes(1000, 0xA5);
  const uint32_t fast = crc32_update(0, bytes.data(), bytes.size());
  crc32_use_reference(true);
  EXPECT_TRUE(crc32_using_reference());
  EXPECT_EQ(crc32_update(0, bytes.data(), bytes.size()), fast);
  crc32_use_reference(false);
  EXPECT_FALSE(crc32_using_reference());
}

TEST(Crc32, DetectsEverySingleBitFlip) {
  std::vector<uint8_t> bytes(64);
  for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<uint8_t>(i * 37);
  const uint32_t good = crc32_update(0, bytes.data(), bytes.size());
  for (size_t i = 0; i < bytes.size(); ++i)
    for (int bit = 0; bit < 8; ++bit) {
      bytes[i] ^= static_cast<uint8_t>(1u << bit);
      ASSERT_NE(crc32_update(0, bytes.data(), bytes.size()), good) << i << ":" << bit;
      bytes[i] ^= static_cast<uint8_t>(1u << bit);
    }
}

}  // namespace
}  // namespace cullnet::nn
