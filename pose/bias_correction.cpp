#include "pose/bias_correction.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <stdexcept>

namespace cullnet::pose {

namespace {
constexpr const char* kFormat = "cullnet-bias-correction";
constexpr int kVersion = 1;
}  // namespace

BiasCorrection fit_z_bias(const std::string& object, const std::vector<double>& z_errors,
                          int bins) {
  if (z_errors.empty()) throw std::invalid_argument("fit_z_bias(" + object + "): no samples");
  if (bins <= 0) throw std::invalid_argument("fit_z_bias(" + object + "): bins must be > 0");
  for (double e : z_errors) {
    if (!std::isfinite(e)) throw std::invalid_argument("fit_z_bias(" + object + "): non-finite");
  }
  BiasCorrection b;
  b.object = object;
  b.bins = bins;
  b.samples = static_cast<long>(z_errors.size());
  const auto [lo, hi] = std::minmax_element(z_errors.begin(), z_errors.end());
  b.range_lo = *lo;
  b.range_hi = *hi;
  const double width = (b.range_hi - b.range_lo) / bins;
  if (!(width > 0)) {
    b.z_offset = b.range_lo;
    return b;
  }
  std::vector<long> count(static_cast<size_t>(bins), 0);
  for (double e : z_errors) {
    const int k = std::min(bins - 1, static_cast<int>((e - b.range_lo) / width));
    ++count[static_cast<size_t>(k)];
  }
  const auto mode = std::max_element(count.begin(), count.end()) - count.begin();
  b.z_offset = b.range_lo + (static_cast<double>(mode) + 0.5) * width;
  return b;
}

Pose apply_bias(const BiasCorrection& bias, const Pose& estimate) {
  Pose p = estimate;
  p.t.z() += bias.z_offset;
  return p;
}

void save_bias(const std::string& path, const BiasCorrection& b) {
  const nlohmann::json j = {{"format", kFormat},       {"version", kVersion},
                            {"object", b.object},      {"bins", b.bins},
                            {"samples", b.samples},    {"range_m", {b.range_lo, b.range_hi}},
                            {"z_offset_m", b.z_offset}};
  std::ofstream f(path);
  if (!f) throw std::runtime_error("save_bias: cannot write '" + path + "'");
  f << j.dump(2) << "\n";
  if (!f) throw std::runtime_error("save_bias: write failed for '" + path + "'");
}

BiasCorrection load_bias(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error("load_bias: cannot open '" + path + "'");
  nlohmann::json j;
  try {
    f >> j;
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error("load_bias: '" + path + "' is not JSON: " + e.what());
  }
  const std::set<std::string> keys = {"format",  "version", "object",    "bins",
                                      "samples", "range_m", "z_offset_m"};
  if (!j.is_object()) throw std::runtime_error("load_bias: '" + path + "' is not an object");
  for (const auto& [key, value] : j.items()) {
    if (keys.count(key) == 0)
      throw std::runtime_error("load_bias: '" + path + "': unknown key '" + key + "'");
  }
  for (const std::string& key : keys) {
    if (!j.contains(key))
      throw std::runtime_error("load_bias: '" + path + "': missing key '" + key + "'");
  }
  BiasCorrection b;
  try {
    if (j.at("format").get<std::string>() != kFormat || j.at("version").get<int>() != kVersion) {
      throw std::runtime_error("load_bias: '" + path + "': not a " + kFormat + " v1 file");
    }
    b.object = j.at("object").get<std::string>();
    b.bins = j.at("bins").get<int>();
    b.samples = j.at("samples").get<long>();
    b.range_lo = j.at("range_m").at(0).get<double>();
    b.range_hi = j.at("range_m").at(1).get<double>();
    b.z_offset = j.at("z_offset_m").get<double>();
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error("load_bias: '" + path + "': " + e.what());
  }
  if (!std::isfinite(b.z_offset)) {
    throw std::runtime_error("load_bias: '" + path + "': z_offset_m is not finite");
  }
  return b;
}

}  // namespace cullnet::pose
