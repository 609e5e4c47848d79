#include "nn/layer.h"

namespace cullnet::nn {

void zero_grad(const std::vector<NamedTensor>& tensors) {
  for (const NamedTensor& t : tensors)
    if (t.param) t.param->grad.zero();
}

}  // namespace cullnet::nn
