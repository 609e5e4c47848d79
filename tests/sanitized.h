// Whether the tests run in the sanitizer build: scripts/test.sh sets CULLNET_SANITIZED
// there, and the slowest tests shrink their sizes under it.
#pragma once

#include <cstdlib>

namespace cullnet::test {

inline bool sanitized() {
  return std::getenv("CULLNET_SANITIZED") != nullptr;
}

}  // namespace cullnet::test
