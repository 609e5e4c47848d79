// The zoom pass's options (pipeline/zoom_window.h), shared by infer, eval, bias and
// train-cull.
#pragma once

#include <CLI/CLI.hpp>
#include <string>

#include "pipeline/shift_views.h"
#include "pipeline/zoom_window.h"

namespace cullnet::app {

// Adds --zoom (auto | off | a share in (0, 1]), --max-zoom, --zoom-passes and --shift-views to
// `cmd`, bound to `zoom`.
inline void add_zoom_options(CLI::App* cmd, pipeline::ZoomOptions& zoom) {
  cmd->add_option_function<std::string>(
         "--zoom",
         [&zoom](const std::string& text) { zoom.fill = pipeline::parse_zoom_fill(text); },
         "Zoom pass: run the KPN again on a window around its best proposal, in which that "
         "proposal's keypoint box takes this share of the window. auto: the share the KPN "
         "file records (its training images' median; off for a file without one); off; or a "
         "number in (0, 1]")
      ->default_str("auto");
  cmd->add_option("--max-zoom", zoom.max_zoom,
                  "Zoom pass: the window is at least 1/this of the image per side")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 64.0));
  cmd->add_option("--zoom-passes", zoom.passes,
                  "Zoom passes, each around the previous pass's best proposal")
      ->capture_default_str()
      ->check(CLI::Range(1, 8));
  cmd->add_option("--shift-views", zoom.shift_views,
                  "Views of the last pass's window, shifted by half a cell of the finest grid; "
                  "each proposal's keypoints are averaged over them before EPnP (1: off)")
      ->capture_default_str()
      ->check(CLI::Range(1, pipeline::kMaxShiftViews));
}

}  // namespace cullnet::app
