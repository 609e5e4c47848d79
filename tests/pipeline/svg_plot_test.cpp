#include "pipeline/svg_plot.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace cullnet::pipeline {
namespace {

int count(const std::string& s, const std::string& what) {
  int n = 0;
  for (size_t p = s.find(what); p != std::string::npos; p = s.find(what, p + 1)) ++n;
  return n;
}

TEST(SvgPlot, ScatterHasOneCirclePerFinitePoint) {
  PlotSeries a{"kpn", {0, 0.5, 1, NAN}, {0.2, 0.4, 0.9, 0.1}, ""};
  PlotSeries b{"cull", {0.3}, {0.3}, "#000"};
  const std::string svg = svg_scatter_plot({a, b}, {"fig", "true", "predicted"});
  EXPECT_EQ(count(svg, "<circle"), 4);
  EXPECT_NE(svg.find("kpn"), std::string::npos);
  EXPECT_NE(svg.find("</svg>"), std::string::npos);
}

TEST(SvgPlot, LineOnePolylinePerSeriesAndEscapedText) {
  PlotSeries a{"a<b", {0, 1, 2}, {0, 1, 4}, ""};
  const std::string svg = svg_line_plot({a, a}, {"x & y", "", ""});
  EXPECT_EQ(count(svg, "<polyline"), 2);
  EXPECT_NE(svg.find("a&lt;b"), std::string::npos);
  EXPECT_NE(svg.find("x &amp; y"), std::string::npos);
}

TEST(SvgPlot, MismatchedSeriesThrow) {
  PlotSeries a{"a", {0, 1}, {0}, ""};
  EXPECT_THROW(svg_line_plot({a}, {}), std::invalid_argument);
}

TEST(SvgPlot, WriteTextFileIsComplete) {
  const auto dir = std::filesystem::temp_directory_path() / "cullnet_svg_test";
  std::filesystem::create_directories(dir);
  const std::string path = (dir / "p.svg").string();
  write_text_file(path, "hello");
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  EXPECT_EQ(ss.str(), "hello");
  EXPECT_THROW(write_text_file((dir / "no" / "such" / "x").string(), "x"), std::runtime_error);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace cullnet::pipeline
