// The "not found" options (pipeline/pose_hypothesis.h), shared by infer and eval.
#pragma once

#include <CLI/CLI.hpp>
#include <map>
#include <string>

#include "pipeline/pose_hypothesis.h"

namespace cullnet::app {

// Adds --detect-by (kpn | cullnet) and --min-confidence to `cmd`, bound to the two fields;
// `threshold_help` says what the threshold decides in this command.
inline void add_detection_options(CLI::App* cmd, pipeline::DetectionScore& detect_by,
                                  double& min_confidence, const std::string& threshold_help) {
  cmd->add_option("--detect-by", detect_by,
                  "The score that decides \"not found\": kpn (the KPN's top confidence for the "
                  "object; measured best, docs/accuracy.md) or cullnet (CullNet's confidence of "
                  "the chosen pose)")
      ->transform(CLI::CheckedTransformer(
          std::map<std::string, pipeline::DetectionScore>{
              {"kpn", pipeline::DetectionScore::kKpn},
              {"cullnet", pipeline::DetectionScore::kCullNet}},
          CLI::ignore_case))
      ->default_str("kpn");
  cmd->add_option("--min-confidence", min_confidence, threshold_help)
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
}

}  // namespace cullnet::app
