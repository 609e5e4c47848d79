#include "pipeline/progress.h"

#include <unistd.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <stdexcept>

namespace cullnet::pipeline {

ProgressBar::ProgressBar(std::string label, int64_t total, int64_t first, std::FILE* out,
                         double min_interval_s)
    : label_(std::move(label)),
      total_(total),
      first_(first),
      out_(out),
      min_interval_s_(min_interval_s),
      tty_(out != nullptr && isatty(fileno(out))),
      start_(std::chrono::steady_clock::now()),
      last_draw_(start_) {
  // Off a terminal a line per draw: draw less often.
  if (!tty_) min_interval_s_ = std::max(min_interval_s_, 5.0);
}

std::string ProgressBar::format_duration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "--:--";
  const int64_t s = static_cast<int64_t>(seconds + 0.5);
  char buf[32];
  if (s >= 3600)
    std::snprintf(buf, sizeof buf, "%lld:%02lld:%02lld", static_cast<long long>(s / 3600),
                  static_cast<long long>(s / 60 % 60), static_cast<long long>(s % 60));
  else
    std::snprintf(buf, sizeof buf, "%02lld:%02lld", static_cast<long long>(s / 60),
                  static_cast<long long>(s % 60));
  return buf;
}

void ProgressBar::update(int64_t iteration, int64_t items, const Terms& terms) {
  items_ += items;
  if (out_ == nullptr) return;
  const auto now = std::chrono::steady_clock::now();
  const double since_draw = std::chrono::duration<double>(now - last_draw_).count();
  const bool last = iteration >= total_;
  if (!last && drawn_ && since_draw < min_interval_s_) return;
  if (!last && !drawn_ && iteration - first_ > 1 && since_draw < min_interval_s_) return;
  last_draw_ = now;
  drawn_ = true;

  const double elapsed = std::chrono::duration<double>(now - start_).count();
  const int64_t done = iteration - first_;
  const double per_it = done > 0 ? elapsed / static_cast<double>(done) : 0;
  const double eta = per_it * static_cast<double>(total_ - iteration);
  const double rate = elapsed > 0 ? static_cast<double>(items_) / elapsed : 0;

  constexpr int kWidth = 20;
  const int filled =
      total_ > 0 ? static_cast<int>(kWidth * static_cast<double>(iteration) / total_) : 0;
  std::string bar(static_cast<size_t>(kWidth), '.');
  for (int i = 0; i < filled && i < kWidth; ++i) bar[static_cast<size_t>(i)] = '#';

  std::string text;
  for (const auto& [name, value] : terms) {
    char buf[64];
    std::snprintf(buf, sizeof buf, " %s %.4g", name.c_str(), value);
    text += buf;
  }
  std::fprintf(out_, "%s%s [%s] %lld/%lld%s | %.1f/s | ETA %s%s", tty_ ? "\r" : "", label_.c_str(),
               bar.c_str(), static_cast<long long>(iteration), static_cast<long long>(total_),
               text.c_str(), rate, format_duration(eta).c_str(), tty_ ? "\033[K" : "\n");
  std::fflush(out_);
}

void ProgressBar::finish() {
  if (out_ != nullptr && tty_ && drawn_) std::fputc('\n', out_);
  drawn_ = false;
}

JsonlLog::JsonlLog(const std::string& path, bool append) {
  if (path.empty()) return;
  f_ = std::fopen(path.c_str(), append ? "a" : "w");
  if (f_ == nullptr) throw std::runtime_error("cannot open log file '" + path + "' for writing");
}

JsonlLog::~JsonlLog() {
  if (f_ != nullptr) std::fclose(f_);
}

void JsonlLog::write(int64_t iteration, int64_t epoch, const Terms& terms,
                     const std::map<std::string, std::string>& extra) {
  if (f_ == nullptr) return;
  nlohmann::ordered_json j;
  j["iteration"] = iteration;
  j["epoch"] = epoch;
  for (const auto& [name, value] : terms) j[name] = value;
  for (const auto& [name, value] : extra) j[name] = value;
  const std::string line = j.dump() + "\n";
  std::fwrite(line.data(), 1, line.size(), f_);
  std::fflush(f_);
}

}  // namespace cullnet::pipeline
