#include "nn/kernels/conv_algorithm.h"

#include <iterator>
#include <vector>

#include "nn/switches.h"

namespace cullnet::nn {

namespace {

constexpr ConvAlgorithm kAll[] = {ConvAlgorithm::Default, ConvAlgorithm::Reference,
                                  ConvAlgorithm::Im2col, ConvAlgorithm::Winograd,
                                  ConvAlgorithm::Auto};

std::vector<std::string> names() {
  std::vector<std::string> v;
  for (ConvAlgorithm a : kAll) v.push_back(to_string(a));
  return v;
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
  return kAll[parse_switch("conv algorithm", name, names())];
}

// The algorithm of each of conv_algo_switch()'s values, in its order.
constexpr ConvAlgorithm kSwitchValues[] = {ConvAlgorithm::Auto, ConvAlgorithm::Reference,
                                           ConvAlgorithm::Im2col, ConvAlgorithm::Winograd};

ConvAlgorithm default_conv_algorithm() {
  return kSwitchValues[conv_algo_switch().index()];
}

void set_default_conv_algorithm(ConvAlgorithm a) {
  Switch& s = conv_algo_switch();
  if (a == ConvAlgorithm::Default)
    s.clear();
  else
    for (int i = 0; i < static_cast<int>(std::size(kSwitchValues)); ++i)
      if (kSwitchValues[i] == a) s.set(i);
}

}  // namespace cullnet::nn
