// Internal helper of the layer kernels: splits an element range [0, n) over the OpenMP
// threads in chunks that start on 64-byte boundaries, or runs it on the calling thread
// when n is too small for threads to pay off.
#pragma once

#include <omp.h>

#include <algorithm>
#include <cstdint>

namespace cullnet::nn::detail {

// Below this many elements an element-wise kernel runs single-threaded.
constexpr int64_t kParallelMinElements = int64_t{1} << 15;

// Calls fn(begin, end) on disjoint ranges covering [0, n).
template <class Fn>
void parallel_ranges(int64_t n, Fn&& fn) {
  if (n < kParallelMinElements || omp_get_max_threads() == 1) {
    fn(int64_t{0}, n);
    return;
  }
#pragma omp parallel
  {
    const int64_t threads = omp_get_num_threads(), t = omp_get_thread_num();
    const int64_t chunk = ((n + threads - 1) / threads + 15) / 16 * 16;
    const int64_t begin = std::min(n, t * chunk), end = std::min(n, begin + chunk);
    if (begin < end) fn(begin, end);
  }
}

}  // namespace cullnet::nn::detail
