#include "pipeline/svg_plot.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace cullnet::pipeline {
namespace {

const char* kPalette[] = {"#1f77b4", "#d62728", "#2ca02c", "#ff7f0e",
                          "#9467bd", "#8c564b", "#e377c2", "#17becf"};

std::string escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '&':
        out += "&amp;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f", v);
  return buf;
}

std::string tick_label(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", v);
  return buf;
}

struct Frame {
  double x0, x1, y0, y1;            // data range
  double left, right, top, bottom;  // pixel box
  double px(double x) const { return left + (x - x0) / (x1 - x0) * (right - left); }
  double py(double y) const { return bottom - (y - y0) / (y1 - y0) * (bottom - top); }
};

Frame make_frame(const std::vector<PlotSeries>& series, const PlotOptions& o) {
  double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300;
  for (const auto& s : series) {
    if (s.x.size() != s.y.size())
      throw std::invalid_argument("plot '" + o.title + "': series '" + s.name +
                                  "' has x and y of different lengths");
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      xmin = std::min(xmin, s.x[i]);
      xmax = std::max(xmax, s.x[i]);
      ymin = std::min(ymin, s.y[i]);
      ymax = std::max(ymax, s.y[i]);
    }
  }
  if (xmin > xmax) xmin = 0, xmax = 1;
  if (ymin > ymax) ymin = 0, ymax = 1;
  if (o.x_min < o.x_max) xmin = o.x_min, xmax = o.x_max;
  if (o.y_min < o.y_max) ymin = o.y_min, ymax = o.y_max;
  if (xmax - xmin < 1e-12) xmax = xmin + 1;
  if (ymax - ymin < 1e-12) ymax = ymin + 1;
  return Frame{xmin, xmax, ymin, ymax, 70.0, o.width - 150.0, 40.0, o.height - 50.0};
}

void draw_axes(std::ostringstream& svg, const Frame& f, const PlotOptions& o) {
  svg << "<rect x=\"0\" y=\"0\" width=\"" << o.width << "\" height=\"" << o.height
      << "\" fill=\"white\"/>\n";
  svg << "<text x=\"" << num(o.width / 2.0) << "\" y=\"22\" text-anchor=\"middle\" "
      << "font-size=\"15\">" << escape(o.title) << "</text>\n";
  constexpr int kTicks = 5;
  for (int i = 0; i <= kTicks; ++i) {
    const double xv = f.x0 + (f.x1 - f.x0) * i / kTicks;
    const double yv = f.y0 + (f.y1 - f.y0) * i / kTicks;
    svg << "<line x1=\"" << num(f.px(xv)) << "\" y1=\"" << num(f.top) << "\" x2=\"" << num(f.px(xv))
        << "\" y2=\"" << num(f.bottom) << "\" stroke=\"#e0e0e0\"/>\n";
    svg << "<line x1=\"" << num(f.left) << "\" y1=\"" << num(f.py(yv)) << "\" x2=\"" << num(f.right)
        << "\" y2=\"" << num(f.py(yv)) << "\" stroke=\"#e0e0e0\"/>\n";
    svg << "<text x=\"" << num(f.px(xv)) << "\" y=\"" << num(f.bottom + 16)
        << "\" text-anchor=\"middle\" font-size=\"11\">" << tick_label(xv) << "</text>\n";
    svg << "<text x=\"" << num(f.left - 6) << "\" y=\"" << num(f.py(yv) + 4)
        << "\" text-anchor=\"end\" font-size=\"11\">" << tick_label(yv) << "</text>\n";
  }
  svg << "<rect x=\"" << num(f.left) << "\" y=\"" << num(f.top) << "\" width=\""
      << num(f.right - f.left) << "\" height=\"" << num(f.bottom - f.top)
      << "\" fill=\"none\" stroke=\"black\"/>\n";
  svg << "<text x=\"" << num((f.left + f.right) / 2) << "\" y=\"" << num(o.height - 12.0)
      << "\" text-anchor=\"middle\" font-size=\"13\">" << escape(o.x_label) << "</text>\n";
  svg << "<text transform=\"translate(18," << num((f.top + f.bottom) / 2)
      << ") rotate(-90)\" text-anchor=\"middle\" font-size=\"13\">" << escape(o.y_label)
      << "</text>\n";
}

void draw_legend(std::ostringstream& svg, const Frame& f, const std::vector<PlotSeries>& series) {
  for (size_t i = 0; i < series.size(); ++i) {
    const std::string color = series[i].color.empty() ? kPalette[i % 8] : series[i].color;
    const double y = f.top + 10 + 18.0 * static_cast<double>(i);
    svg << "<rect x=\"" << num(f.right + 10) << "\" y=\"" << num(y - 8) << "\" width=\"12\" "
        << "height=\"12\" fill=\"" << color << "\"/>\n";
    svg << "<text x=\"" << num(f.right + 27) << "\" y=\"" << num(y + 2) << "\" font-size=\"11\">"
        << escape(series[i].name) << "</text>\n";
  }
}

std::string plot(const std::vector<PlotSeries>& series, const PlotOptions& o, bool lines) {
  const Frame f = make_frame(series, o);
  std::ostringstream svg;
  svg << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << o.width << "\" height=\""
      << o.height << "\" font-family=\"sans-serif\">\n";
  draw_axes(svg, f, o);
  for (size_t i = 0; i < series.size(); ++i) {
    const auto& s = series[i];
    const std::string color = s.color.empty() ? kPalette[i % 8] : s.color;
    if (lines) {
      svg << "<polyline fill=\"none\" stroke=\"" << color << "\" stroke-width=\"2\" points=\"";
      for (size_t j = 0; j < s.x.size(); ++j) {
        if (!std::isfinite(s.x[j]) || !std::isfinite(s.y[j])) continue;
        svg << num(f.px(s.x[j])) << "," << num(f.py(s.y[j])) << " ";
      }
      svg << "\"/>\n";
    } else {
      for (size_t j = 0; j < s.x.size(); ++j) {
        if (!std::isfinite(s.x[j]) || !std::isfinite(s.y[j])) continue;
        svg << "<circle cx=\"" << num(f.px(s.x[j])) << "\" cy=\"" << num(f.py(s.y[j]))
            << "\" r=\"2.5\" fill=\"" << color << "\" fill-opacity=\"0.6\"/>\n";
      }
    }
  }
  draw_legend(svg, f, series);
  svg << "</svg>\n";
  return svg.str();
}

}  // namespace

std::string svg_line_plot(const std::vector<PlotSeries>& series, const PlotOptions& options) {
  return plot(series, options, true);
}

std::string svg_scatter_plot(const std::vector<PlotSeries>& series, const PlotOptions& options) {
  return plot(series, options, false);
}

void write_text_file(const std::string& path, const std::string& text) {
  const std::string tmp = path + ".tmp-" + std::to_string(getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw std::runtime_error("cannot write '" + path + "'");
    out << text;
    out.flush();
    if (!out) throw std::runtime_error("error writing '" + path + "'");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw std::runtime_error("cannot rename '" + tmp + "' to '" + path + "'");
  }
}

}  // namespace cullnet::pipeline
