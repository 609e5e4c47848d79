// The process-wide switches, one module for all: each is an environment variable with a
// fixed list of values, read once (on first use), which the program may override (set()).
// The first value is the default, also when the variable is unset or empty; any other
// value is an error, std::invalid_argument naming the variable and the accepted values:
//   CULLNET_GEMM: unknown value 'x' (expected eigen or eigen_product)
// `cullnet info` prints every switch with its value in force and where it came from.
//
//   CULLNET_CONV_ALGO   auto | reference | im2col | winograd
//                       the conv kernel (nn/kernels/conv_algorithm.h); a layer's own
//                       Conv2d::set_algorithm wins over it
//   CULLNET_GEMM        eigen | eigen_product
//                       the GEMM under im2col and Winograd (nn/kernels/gemm.h)
//   CULLNET_FUSED_NORM  on | off
//                       a norm layer applies the activation that follows it (and in a
//                       bottleneck, the shortcut add) in its own pass; the default of
//                       CullNetResNet::set_fused_norm and ConvBnAct::set_fused_norm
#pragma once

#include <atomic>
#include <mutex>
#include <string>
#include <vector>

namespace cullnet::nn {

enum class SwitchSource { Default, Environment, Program };

// "default", "environment", "program".
const char* to_string(SwitchSource s);

// `text` as an index into `values`, the vocabulary of `what` (a switch's variable, or the
// name of an option); throws std::invalid_argument in the format above otherwise.
int parse_switch(const std::string& what, const std::string& text,
                 const std::vector<std::string>& values);

class Switch {
 public:
  Switch(std::string variable, std::vector<std::string> values);
  Switch(const Switch&) = delete;
  Switch& operator=(const Switch&) = delete;

  const std::string& variable() const { return variable_; }
  const std::vector<std::string>& values() const { return values_; }
  // The value in force, as an index into values(): set()'s, else the environment's, else 0.
  // Throws (see above) while the environment's value is not one of values(). Thread-safe.
  int index() const;
  const std::string& value() const { return values_[index()]; }
  SwitchSource source() const;
  // Overrides the environment with values()[index]; clear() restores it.
  void set(int index);
  void clear() { override_.store(-1); }

 private:
  int environment() const;  // -1: unset or empty

  static constexpr int kUnread = -2;
  std::string variable_;
  std::vector<std::string> values_;
  mutable std::mutex read_;
  mutable std::atomic<int> environment_{kUnread};
  std::atomic<int> override_{-1};
};

Switch& conv_algo_switch();   // CULLNET_CONV_ALGO
Switch& gemm_switch();        // CULLNET_GEMM
Switch& fused_norm_switch();  // CULLNET_FUSED_NORM
// The three, in that order.
std::vector<Switch*> all_switches();

// Whether CULLNET_FUSED_NORM is on (the default).
bool fused_norm_default();

}  // namespace cullnet::nn
