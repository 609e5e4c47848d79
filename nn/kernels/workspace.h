// Workspace: scratch buffers that live across calls, so that a forward pass with stable
// shapes never allocates (first writes to fresh pages are what this machine pays most
// for). Buffers grow to the largest request and are kept; large ones use huge pages
// (Tensor's allocator).
//
// Each host thread that runs layers gets its own Workspace (for_this_thread()), which
// its OpenMP workers share by slicing: private(slot, floats, thread) gives thread t its
// own 64-byte aligned slice of a slot. Pointers stay valid until the next get/private
// request for the same slot with a larger size.
#pragma once

#include <array>
#include <cstdint>

#include "nn/tensor.h"

namespace cullnet::nn {

class Workspace {
 public:
  enum Slot {
    kColumns,
    kWinogradInput,
    kWinogradOutput,
    kWinogradWeights,
    kPartial,
    kPackedA,
    kOutput,
    kSlotCount
  };

  static Workspace& for_this_thread();

  // A buffer of at least `floats` floats for `slot`; call outside parallel regions.
  float* get(Slot slot, int64_t floats);
  // Reserves `threads` slices of `floats` floats each in `slot`; call outside parallel
  // regions, then hand out slice(slot, floats, t) inside.
  float* reserve_private(Slot slot, int64_t floats, int threads);
  static int64_t slice_stride(int64_t floats) { return (floats + 15) / 16 * 16; }

 private:
  std::array<Tensor, kSlotCount> buffers_;
};

}  // namespace cullnet::nn
