// Plots as SVG files a person can open in a browser, written by hand (no plotting
// library): line plots for accuracy-vs-threshold and learning curves, scatter plots for
// confidence vs the true calibrated confidence (the paper's Figure 1).
#pragma once

#include <string>
#include <vector>

namespace cullnet::pipeline {

struct PlotSeries {
  std::string name;
  std::vector<double> x, y;  // same length; non-finite points are skipped
  std::string color;         // CSS colour; empty: the next one of a fixed palette
};

struct PlotOptions {
  std::string title, x_label, y_label;
  int width = 640, height = 420;
  // Axis ranges; when lo >= hi the range is taken from the data.
  double x_min = 0, x_max = 0, y_min = 0, y_max = 0;
};

// Both return the SVG text; they throw std::invalid_argument when a series' x and y
// lengths differ.
std::string svg_line_plot(const std::vector<PlotSeries>& series, const PlotOptions& options);
std::string svg_scatter_plot(const std::vector<PlotSeries>& series, const PlotOptions& options);

// Writes text to a file atomically (temporary file + rename); throws naming the file.
void write_text_file(const std::string& path, const std::string& text);

}  // namespace cullnet::pipeline
