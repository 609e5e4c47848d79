#include "pipeline/progress.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

namespace cullnet::pipeline {
namespace {

TEST(Progress, DurationFormat) {
  EXPECT_EQ(ProgressBar::format_duration(0), "00:00");
  EXPECT_EQ(ProgressBar::format_duration(125), "02:05");
  EXPECT_EQ(ProgressBar::format_duration(3723), "1:02:03");
  EXPECT_EQ(ProgressBar::format_duration(-1), "--:--");
}

TEST(Progress, BarWritesIterationAndTerms) {
  std::FILE* f = std::tmpfile();
  ASSERT_NE(f, nullptr);
  ProgressBar bar("kpn", 3, 0, f, 0);
  bar.update(1, 4, {{"loss", 1.5}});
  bar.update(3, 4, {{"loss", 0.25}, {"kp", 0.125}});
  bar.finish();
  std::rewind(f);
  char buf[4096] = {};
  const size_t n = std::fread(buf, 1, sizeof buf - 1, f);
  std::fclose(f);
  const std::string text(buf, n);
  EXPECT_NE(text.find("3/3"), std::string::npos) << text;
  EXPECT_NE(text.find("kp 0.125"), std::string::npos) << text;
  EXPECT_NE(text.find("ETA"), std::string::npos) << text;
}

TEST(Progress, JsonlAppendsOneObjectPerLine) {
  const auto path = (std::filesystem::temp_directory_path() / "cullnet_log_test.jsonl").string();
  {
    JsonlLog log(path, false);
    log.write(1, 0, {{"loss", 2.0}});
  }
  {
    JsonlLog log(path, true);
    log.write(2, 0, {{"loss", 1.0}}, {{"stage", "1"}});
  }
  std::ifstream in(path);
  std::string line;
  std::vector<nlohmann::json> rows;
  while (std::getline(in, line)) rows.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[1]["iteration"], 2);
  EXPECT_DOUBLE_EQ(rows[1]["loss"].get<double>(), 1.0);
  EXPECT_EQ(rows[1]["stage"], "1");
  std::filesystem::remove(path);
  EXPECT_THROW(
      JsonlLog((std::filesystem::temp_directory_path() / "no-such-dir" / "x.jsonl").string(),
               false),
      std::runtime_error);
}

}  // namespace
}  // namespace cullnet::pipeline
