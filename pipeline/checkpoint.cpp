#include "pipeline/checkpoint.h"

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <utility>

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

// "key 'width' is 0.03125 in the checkpoint, 0.0625 requested" or "" when they agree.
std::string difference(const nn::TensorFile& file, const std::string& key,
                       const std::string& wanted) {
  auto it = file.metadata.find(key);
  if (it == file.metadata.end()) return "'" + key + "' is missing from the checkpoint";
  if (it->second == wanted) return "";
  return "'" + key + "' is " + it->second + " in the checkpoint, " + wanted + " requested";
}

}  // namespace

void write_counters(nn::TensorFile& file, const TrainCounters& c) {
  file.metadata["train/kind"] = c.kind;
  file.metadata["train/epoch"] = std::to_string(c.epoch);
  file.metadata["train/batch"] = std::to_string(c.batch);
  file.metadata["train/iteration"] = std::to_string(c.iteration);
  file.metadata["train/seed"] = std::to_string(c.seed);
  if (c.stage > 0) file.metadata["train/stage"] = std::to_string(c.stage);
  if (!c.plan.empty()) {
    file.metadata["train/plan_iterations"] = std::to_string(c.plan.iterations);
    file.metadata["train/plan_stage2"] = std::to_string(c.plan.stage2_iteration);
    std::string steps;
    for (int64_t v : c.plan.lr_steps) steps += (steps.empty() ? "" : ",") + std::to_string(v);
    file.metadata["train/plan_lr_steps"] = steps;
    file.metadata["train/plan_scaled"] = c.plan.scaled ? "1" : "0";
  }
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
  if (file.metadata.count("train/stage"))
    c.stage = static_cast<int>(parse_u64(file, "train/stage", source));
  if (file.metadata.count("train/plan_iterations")) {
    c.plan.iterations = static_cast<int64_t>(parse_u64(file, "train/plan_iterations", source));
    const std::string& s2 = file.metadata.at("train/plan_stage2");
    c.plan.stage2_iteration =
        s2 == "-1" ? -1 : static_cast<int64_t>(parse_u64(file, "train/plan_stage2", source));
    std::stringstream steps(file.metadata.count("train/plan_lr_steps")
                                ? file.metadata.at("train/plan_lr_steps")
                                : std::string());
    std::string item;
    while (std::getline(steps, item, ',')) {
      char* end = nullptr;
      const long long v = std::strtoll(item.c_str(), &end, 10);
      if (item.empty() || end != item.c_str() + item.size() || v < 0 ||
          (!c.plan.lr_steps.empty() && v <= c.plan.lr_steps.back()))
        throw nn::FormatError(source + ": metadata 'train/plan_lr_steps' = '" +
                              file.metadata.at("train/plan_lr_steps") +
                              "' is not an ascending list of counts");
      c.plan.lr_steps.push_back(v);
    }
    c.plan.scaled =
        file.metadata.count("train/plan_scaled") && file.metadata.at("train/plan_scaled") == "1";
  }
  return c;
}

Checkpointer::Checkpointer(std::string path, std::string log_path, TrainRun run, bool writer)
    : path_(std::move(path)),
      log_path_(std::move(log_path)),
      run_(std::move(run)),
      writer_(writer) {}

TrainCounters Checkpointer::start(bool resume, const std::vector<nn::NamedTensor>& tensors,
                                  nn::Sgd& sgd, Communicator& comm) const {
  TrainCounters counters;
  counters.kind = run_.kind;
  counters.seed = run_.seed;
  // A run killed while saving left its temporary beside the checkpoint; nothing else
  // would ever remove it.
  if (writer_)
    for (const std::string& f : nn::remove_stale_temporaries(path_))
      std::fprintf(stderr, "checkpoint: removed stale temporary %s\n", f.c_str());
  if (resume) {
    if (!std::filesystem::exists(path_))
      throw std::invalid_argument(path_ +
                                  ": no checkpoint to resume from (run without --resume "
                                  "to start afresh)");
    const nn::TensorFile file = nn::load_tensor_file(path_);
    counters = read_counters(file, path_, run_.kind);
    if (counters.seed != run_.seed)
      throw std::invalid_argument(path_ + ": checkpoint seed " + std::to_string(counters.seed) +
                                  " differs from --seed " + std::to_string(run_.seed));
    for (const auto& [key, value] : run_.network) {
      const std::string d = difference(file, key, value);
      if (!d.empty())
        throw std::invalid_argument(path_ + ": checkpoint of another network: " + d +
                                    " (resume with the options of the run that wrote it)");
    }
    // Checkpoints older than data-parallel training have no global batch: not checked.
    auto gb = file.metadata.find("train/global_batch");
    if (gb != file.metadata.end() && gb->second != std::to_string(run_.global_batch))
      throw std::invalid_argument(path_ + ": checkpoint of a run with global batch " + gb->second +
                                  ", --batch is " + std::to_string(run_.global_batch) +
                                  " (the rank count may change, the global batch may not)");
    nn::apply_weights(file, path_, tensors);
    sgd.load_state(file, path_);
    if (writer_ && !log_path_.empty()) truncate_log(log_path_, counters.iteration);
  }
  // Every rank starts from rank 0's weights (and checks that all hold the same network).
  comm.broadcast(tensors);
  // Only now that everything has been read and checked: bad input leaves no folder behind.
  if (writer_) std::filesystem::create_directories(std::filesystem::path(path_).parent_path());
  return counters;
}

TrainCounters Checkpointer::peek(bool resume) const {
  TrainCounters counters;
  counters.kind = run_.kind;
  counters.seed = run_.seed;
  if (!resume || !std::filesystem::exists(path_)) return counters;
  return read_counters(nn::load_tensor_file(path_), path_, run_.kind);
}

void Checkpointer::save(const std::vector<nn::NamedTensor>& tensors, const nn::Sgd& sgd,
                        const TrainCounters& counters) const {
  if (!writer_) return;
  nn::TensorFile file;
  file.metadata = run_.network;
  file.metadata["train/global_batch"] = std::to_string(run_.global_batch);
  nn::add_weights(file, tensors);
  sgd.save_state(file);
  write_counters(file, counters);
  nn::save_tensor_file(path_, file);
}

void truncate_log(const std::string& path, int64_t last) {
  std::ifstream in(path);
  if (!in) return;
  std::ostringstream kept;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    try {
      if (nlohmann::json::parse(line).at("iteration").get<int64_t>() <= last) kept << line << "\n";
    } catch (const std::exception&) {
      // A line cut by a kill: dropped.
    }
  }
  in.close();
  std::ofstream out(path, std::ios::trunc);
  out << kept.str();
  out.close();
  if (!out) throw std::runtime_error(path + ": cannot rewrite the training log");
}

}  // namespace cullnet::pipeline
