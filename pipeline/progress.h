// Training progress for people (a one-line bar on stderr) and for programs (a JSONL log
// with one JSON object per logged step).
//
// The bar shows the iteration, the named loss terms, images/s and the time left; on a
// terminal it redraws one line ("\r"), otherwise (a log file, CI) it prints a full line
// at most every `min_interval_s` seconds so logs stay readable.
#pragma once

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <utility>
#include <vector>

namespace cullnet::pipeline {

// Named scalar values of one step, in display order (e.g. {"loss", 1.2}, {"kp", 0.4}).
using Terms = std::vector<std::pair<std::string, double>>;

class ProgressBar {
 public:
  // `total` iterations in the whole run, `first` the iteration it starts at (resume).
  ProgressBar(std::string label, int64_t total, int64_t first = 0, std::FILE* out = stderr,
              double min_interval_s = 0.5);

  // After iteration `iteration` (1-based count of finished iterations) that processed
  // `items` images or patches; redraws when due (always on the last iteration).
  void update(int64_t iteration, int64_t items, const Terms& terms);
  // Ends the line.
  void finish();
  // The run's total changed (a schedule fitted to a time budget).
  void set_total(int64_t total) { total_ = total; }

  // "1:02:03" or "02:03".
  static std::string format_duration(double seconds);

 private:
  std::string label_;
  int64_t total_, first_;
  std::FILE* out_;
  double min_interval_s_;
  bool tty_;
  bool drawn_ = false;
  int64_t items_ = 0;
  std::chrono::steady_clock::time_point start_, last_draw_;
};

// Appends one JSON object per line; flushed after every line so a killed run keeps
// everything it logged. A resumed run opens the same file and appends.
class JsonlLog {
 public:
  // Empty path: a log that writes nothing. Throws std::runtime_error naming the file.
  explicit JsonlLog(const std::string& path, bool append);
  ~JsonlLog();
  JsonlLog(const JsonlLog&) = delete;
  JsonlLog& operator=(const JsonlLog&) = delete;

  // {"iteration": .., "epoch": .., <terms>..., <extra strings>...}
  void write(int64_t iteration, int64_t epoch, const Terms& terms,
             const std::map<std::string, std::string>& extra = {});

 private:
  std::FILE* f_ = nullptr;
};

}  // namespace cullnet::pipeline
