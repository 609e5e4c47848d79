#include "pipeline/checkpoint.h"

#include <cerrno>
#include <cstdlib>

namespace cullnet::pipeline {
namespace {

uint64_t parse_u64(const nn::TensorFile& f, const std::string& key, const std::string& source) {
  auto it = f.metadata.find(key);
  if (it == f.metadata.end())
    throw nn::FormatError(source + ": not a training checkpoint (no metadata key '" + key + "')");
  const std::string& s = it->second;
  char* end = nullptr;
  errno = 0;
  const unsigned long long v = std::strtoull(s.c_str(), &end, 10);
  if (s.empty() || errno != 0 || end != s.c_str() + s.size() || s[0] == '-')
    throw nn::FormatError(source + ": metadata '" + key + "' = '" + s + "' is not a count");
  return v;
}

}  // namespace

void write_counters(nn::TensorFile& file, const TrainCounters& c) {
  file.metadata["train/kind"] = c.kind;
  file.metadata["train/epoch"] = std::to_string(c.epoch);
  file.metadata["train/batch"] = std::to_string(c.batch);
  file.metadata["train/iteration"] = std::to_string(c.iteration);
  file.metadata["train/seed"] = std::to_string(c.seed);
}

TrainCounters read_counters(const nn::TensorFile& file, const std::string& source,
                            const std::string& expected_kind) {
  TrainCounters c;
  auto it = file.metadata.find("train/kind");
  if (it == file.metadata.end())
    throw nn::FormatError(source + ": not a training checkpoint (no metadata key 'train/kind')");
  c.kind = it->second;
  if (c.kind != expected_kind)
    throw nn::FormatError(source + ": a '" + c.kind + "' checkpoint, expected '" + expected_kind +
                          "'");
  c.epoch = static_cast<int64_t>(parse_u64(file, "train/epoch", source));
  c.batch = static_cast<int64_t>(parse_u64(file, "train/batch", source));
  c.iteration = static_cast<int64_t>(parse_u64(file, "train/iteration", source));
  c.seed = parse_u64(file, "train/seed", source);
  return c;
}

}  // namespace cullnet::pipeline
