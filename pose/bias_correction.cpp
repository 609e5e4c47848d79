#include "pose/bias_correction.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <stdexcept>

namespace cullnet::pose {

namespace {
constexpr const char* kFormat = "cullnet-bias-correction";
constexpr int kVersion = 2;

double median_of(std::vector<double> v) {
  const size_t n = v.size();
  std::nth_element(v.begin(), v.begin() + static_cast<long>(n / 2), v.end());
  const double hi = v[n / 2];
  if (n % 2 == 1) return hi;
  return 0.5 * (hi + *std::max_element(v.begin(), v.begin() + static_cast<long>(n / 2)));
}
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

void check_z_bias(BiasCorrection& b, const std::vector<double>& z_errors, bool force,
                  const BiasEvidence* evidence) {
  if (z_errors.empty()) throw std::invalid_argument("check_z_bias(" + b.object + "): no samples");
  b.fitted_offset = b.z_offset;
  std::vector<double> before, after;
  for (double e : z_errors) {
    before.push_back(std::abs(e));
    after.push_back(std::abs(e - b.fitted_offset));
  }
  b.median_abs_before = median_of(before);
  b.median_abs_after = median_of(after);
  b.reason.clear();
  char buf[200];
  if (static_cast<long>(z_errors.size()) < kMinBiasSamples) {
    std::snprintf(buf, sizeof buf, "%zu samples, fewer than %ld", z_errors.size(), kMinBiasSamples);
    b.reason = buf;
  } else if (!(b.median_abs_after < b.median_abs_before)) {
    std::snprintf(buf, sizeof buf,
                  "the offset %.4f m does not lower the median |e_z| (%.4f m before, %.4f m "
                  "after)",
                  b.fitted_offset, b.median_abs_before, b.median_abs_after);
    b.reason = buf;
  } else if (evidence != nullptr) {
    const BiasEvidence& v = *evidence;
    if (v.proj_before.size() != z_errors.size() || v.proj_after.size() != z_errors.size() ||
        v.add_before.size() != z_errors.size() || v.add_after.size() != z_errors.size())
      throw std::invalid_argument("check_z_bias(" + b.object +
                                  "): evidence of another length than the errors");
    const double p0 = median_of(v.proj_before), p1 = median_of(v.proj_after);
    const double a0 = median_of(v.add_before), a1 = median_of(v.add_after);
    if (p1 > p0) {
      std::snprintf(buf, sizeof buf,
                    "the offset %.4f m raises the median 2D error (%.2f px before, %.2f px after)",
                    b.fitted_offset, p0, p1);
      b.reason = buf;
    } else if (a1 > a0) {
      std::snprintf(buf, sizeof buf,
                    "the offset %.4f m raises the median ADD (%.4f m before, %.4f m after)",
                    b.fitted_offset, a0, a1);
      b.reason = buf;
    }
  }
  b.accepted = b.reason.empty();
  b.z_offset = (b.accepted || force) ? b.fitted_offset : 0.0;
}

Pose apply_bias(const BiasCorrection& bias, const Pose& estimate) {
  Pose p = estimate;
  p.t.z() += bias.z_offset;
  return p;
}

void save_bias(const std::string& path, const BiasCorrection& b) {
  const nlohmann::json j = {{"format", kFormat},
                            {"version", kVersion},
                            {"object", b.object},
                            {"bins", b.bins},
                            {"samples", b.samples},
                            {"range_m", {b.range_lo, b.range_hi}},
                            {"z_offset_m", b.z_offset},
                            {"fitted_offset_m", b.fitted_offset},
                            {"accepted", b.accepted},
                            {"reason", b.reason},
                            {"median_abs_ez_m", {b.median_abs_before, b.median_abs_after}}};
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
  std::set<std::string> keys = {"format",  "version", "object",    "bins",
                                "samples", "range_m", "z_offset_m"};
  if (!j.is_object()) throw std::runtime_error("load_bias: '" + path + "' is not an object");
  const bool v2 =
      j.contains("version") && j["version"].is_number_integer() && j["version"].get<int>() == 2;
  if (v2) keys.insert({"fitted_offset_m", "accepted", "reason", "median_abs_ez_m"});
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
    const int version = j.at("version").get<int>();
    if (j.at("format").get<std::string>() != kFormat || (version != 1 && version != kVersion)) {
      throw std::runtime_error("load_bias: '" + path + "': not a " + kFormat +
                               " file of version 1 or 2");
    }
    b.object = j.at("object").get<std::string>();
    b.bins = j.at("bins").get<int>();
    b.samples = j.at("samples").get<long>();
    b.range_lo = j.at("range_m").at(0).get<double>();
    b.range_hi = j.at("range_m").at(1).get<double>();
    b.z_offset = j.at("z_offset_m").get<double>();
    b.fitted_offset = b.z_offset;
    if (v2) {
      b.fitted_offset = j.at("fitted_offset_m").get<double>();
      b.accepted = j.at("accepted").get<bool>();
      b.reason = j.at("reason").get<std::string>();
      b.median_abs_before = j.at("median_abs_ez_m").at(0).get<double>();
      b.median_abs_after = j.at("median_abs_ez_m").at(1).get<double>();
    }
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error("load_bias: '" + path + "': " + e.what());
  }
  if (!std::isfinite(b.z_offset)) {
    throw std::runtime_error("load_bias: '" + path + "': z_offset_m is not finite");
  }
  return b;
}

}  // namespace cullnet::pose
