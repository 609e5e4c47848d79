#include "nn/kernels/conv_algorithm.h"

#include <atomic>
#include <cstdlib>
#include <stdexcept>

namespace cullnet::nn {

namespace {

ConvAlgorithm from_environment() {
  const char* env = std::getenv("CULLNET_CONV_ALGO");
  if (!env || !*env) return ConvAlgorithm::Auto;
  const ConvAlgorithm a = parse_conv_algorithm(env);
  return a == ConvAlgorithm::Default ? ConvAlgorithm::Auto : a;
}

std::atomic<ConvAlgorithm>& override_slot() {
  static std::atomic<ConvAlgorithm> slot{ConvAlgorithm::Default};
  return slot;
}

}  // namespace

std::string to_string(ConvAlgorithm a) {
  switch (a) {
    case ConvAlgorithm::Default:
      return "default";
    case ConvAlgorithm::Reference:
      return "reference";
    case ConvAlgorithm::Im2col:
      return "im2col";
    case ConvAlgorithm::Winograd:
      return "winograd";
    case ConvAlgorithm::Auto:
      return "auto";
  }
  return "?";
}

ConvAlgorithm parse_conv_algorithm(const std::string& name) {
  for (ConvAlgorithm a : {ConvAlgorithm::Default, ConvAlgorithm::Reference, ConvAlgorithm::Im2col,
                          ConvAlgorithm::Winograd, ConvAlgorithm::Auto})
    if (name == to_string(a)) return a;
  throw std::invalid_argument("unknown conv algorithm '" + name +
                              "' (expected reference, im2col, winograd, auto or default)");
}

ConvAlgorithm default_conv_algorithm() {
  static const ConvAlgorithm env = from_environment();
  const ConvAlgorithm o = override_slot().load();
  return o == ConvAlgorithm::Default ? env : o;
}

void set_default_conv_algorithm(ConvAlgorithm a) {
  override_slot().store(a);
}

}  // namespace cullnet::nn
