// CRC-32 as used by zlib, PNG and gzip (CRC-32/ISO-HDLC): reflected polynomial 0xEDB88320,
// initial value 0xFFFFFFFF, final XOR 0xFFFFFFFF. crc32("123456789") == 0xCBF43926, and
// Python's zlib.crc32 gives the same values, so tensor files can be checked without us.
//
// Incremental use: crc = crc32_update(0, a, na); crc = crc32_update(crc, b, nb); equals
// crc32_update(0, a ++ b, na + nb).
#pragma once

#include <cstddef>
#include <cstdint>

namespace cullnet::nn {

// Fast path (slicing-by-8 tables) unless crc32_use_reference(true) was called.
uint32_t crc32_update(uint32_t crc, const void* data, size_t size);

// Plain bit-at-a-time loop, the definition the fast path is tested against.
uint32_t crc32_update_reference(uint32_t crc, const void* data, size_t size);

// Runtime switch: true routes crc32_update through the reference loop.
void crc32_use_reference(bool on);
bool crc32_using_reference();

}  // namespace cullnet::nn
