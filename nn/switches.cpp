#include "nn/switches.h"

#include <cstdlib>
#include <stdexcept>
#include <utility>

namespace cullnet::nn {

const char* to_string(SwitchSource s) {
  switch (s) {
    case SwitchSource::Default:
      return "default";
    case SwitchSource::Environment:
      return "environment";
    case SwitchSource::Program:
      return "program";
  }
  return "?";
}

int parse_switch(const std::string& what, const std::string& text,
                 const std::vector<std::string>& values) {
  for (size_t i = 0; i < values.size(); ++i)
    if (text == values[i]) return static_cast<int>(i);
  std::string expected;
  for (size_t i = 0; i < values.size(); ++i) {
    if (i > 0) expected += i + 1 == values.size() ? " or " : ", ";
    expected += values[i];
  }
  throw std::invalid_argument(what + ": unknown value '" + text + "' (expected " + expected + ")");
}

Switch::Switch(std::string variable, std::vector<std::string> values)
    : variable_(std::move(variable)), values_(std::move(values)) {
  if (values_.empty()) throw std::logic_error("Switch " + variable_ + ": no values");
}

int Switch::environment() const {
  const int e = environment_.load(std::memory_order_acquire);
  if (e != kUnread) return e;
  // A bad value throws and leaves the switch unread: every later use reports it again.
  const std::lock_guard<std::mutex> lock(read_);
  const char* env = std::getenv(variable_.c_str());
  const int read = env && *env ? parse_switch(variable_, env, values_) : -1;
  environment_.store(read, std::memory_order_release);
  return read;
}

int Switch::index() const {
  const int o = override_.load();
  if (o >= 0) return o;
  const int e = environment();
  return e >= 0 ? e : 0;
}

SwitchSource Switch::source() const {
  if (override_.load() >= 0) return SwitchSource::Program;
  return environment() >= 0 ? SwitchSource::Environment : SwitchSource::Default;
}

void Switch::set(int index) {
  if (index < 0 || index >= static_cast<int>(values_.size()))
    throw std::invalid_argument("Switch " + variable_ + ": no value " + std::to_string(index));
  override_.store(index);
}

Switch& conv_algo_switch() {
  static Switch s("CULLNET_CONV_ALGO", {"auto", "reference", "im2col", "winograd"});
  return s;
}

Switch& gemm_switch() {
  static Switch s("CULLNET_GEMM", {"eigen", "eigen_product"});
  return s;
}

Switch& fused_norm_switch() {
  static Switch s("CULLNET_FUSED_NORM", {"on", "off"});
  return s;
}

std::vector<Switch*> all_switches() {
  return {&conv_algo_switch(), &gemm_switch(), &fused_norm_switch()};
}

bool fused_norm_default() {
  return fused_norm_switch().index() == 0;
}

}  // namespace cullnet::nn
