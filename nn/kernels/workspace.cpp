#include "nn/kernels/workspace.h"

namespace cullnet::nn {

Workspace& Workspace::for_this_thread() {
  thread_local Workspace ws;
  return ws;
}

float* Workspace::get(Slot slot, int64_t floats) {
  Tensor& t = buffers_[slot];
  if (t.numel() < floats) t.resize({floats});
  return t.data();
}

float* Workspace::reserve_private(Slot slot, int64_t floats, int threads) {
  return get(slot, slice_stride(floats) * threads);
}

}  // namespace cullnet::nn
