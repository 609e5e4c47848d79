// `cullnet info`: the process-wide switches (nn/switches.h) in force, each with where its
// value came from, and a bad value in the environment is an error that names the variable
// and the accepted values.
#include <gtest/gtest.h>
#include <stdlib.h>

#include <filesystem>
#include <string>

#include "cli_util.h"

namespace cullnet::test {
namespace {

class CliInfo : public ::testing::Test {
 protected:
  void SetUp() override {
    // The child inherits this environment: start from no switch set.
    for (const char* v : {"CULLNET_CONV_ALGO", "CULLNET_GEMM", "CULLNET_FUSED_NORM"}) ::unsetenv(v);
    dir_ = cli_scratch_dir("info");
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::string dir_;
};

// The line of `out` that starts with "  <variable> " ("" if none).
std::string line_of(const std::string& out, const std::string& variable) {
  const std::string key = "  " + variable + " ";
  const size_t at = out.find(key);
  if (at == std::string::npos) return "";
  return out.substr(at, out.find('\n', at) - at);
}

TEST_F(CliInfo, PrintsEverySwitchAndWhereItsValueCameFrom) {
  const Outcome plain = run_cullnet({"info"}, dir_, "plain");
  ASSERT_EQ(plain.exit_code, 0) << describe({"info"}, plain);
  EXPECT_NE(line_of(plain.out, "CULLNET_CONV_ALGO").find("= auto (default;"), std::string::npos)
      << plain.out;
  EXPECT_NE(line_of(plain.out, "CULLNET_GEMM").find("= eigen (default;"), std::string::npos)
      << plain.out;
  EXPECT_NE(line_of(plain.out, "CULLNET_FUSED_NORM").find("= on (default;"), std::string::npos)
      << plain.out;

  const Outcome set =
      run_cullnet({"info"}, dir_, "set", {"CULLNET_GEMM=eigen_product", "CULLNET_FUSED_NORM=off"});
  ASSERT_EQ(set.exit_code, 0) << describe({"info"}, set);
  EXPECT_NE(line_of(set.out, "CULLNET_GEMM").find("= eigen_product (environment;"),
            std::string::npos)
      << set.out;
  EXPECT_NE(line_of(set.out, "CULLNET_FUSED_NORM").find("= off (environment;"), std::string::npos)
      << set.out;
  EXPECT_NE(line_of(set.out, "CULLNET_CONV_ALGO").find("= auto (default;"), std::string::npos)
      << set.out;
}

TEST_F(CliInfo, ArchitectureDescriptionEndsWithTheSwitches) {
  const std::vector<std::string> args = {"info", "--arch", "cullnet", "--width", "0.125"};
  const Outcome o = run_cullnet(args, dir_, "arch", {"CULLNET_CONV_ALGO=im2col"});
  ASSERT_EQ(o.exit_code, 0) << describe(args, o);
  EXPECT_NE(o.out.find("cullnet"), std::string::npos) << o.out;
  EXPECT_NE(line_of(o.out, "CULLNET_CONV_ALGO").find("= im2col (environment;"), std::string::npos)
      << o.out;
}

TEST_F(CliInfo, BadSwitchValueNamesTheVariableAndTheValues) {
  const Outcome o = run_cullnet({"info"}, dir_, "bad", {"CULLNET_CONV_ALGO=fastest"});
  EXPECT_EQ(o.exit_code, 1) << describe({"info"}, o);
  EXPECT_NE(o.err.find("CULLNET_CONV_ALGO: unknown value 'fastest' (expected auto, reference, "
                       "im2col or winograd)"),
            std::string::npos)
      << o.err;
  const Outcome g = run_cullnet({"info"}, dir_, "bad_gemm", {"CULLNET_GEMM=packed"});
  EXPECT_EQ(g.exit_code, 1) << describe({"info"}, g);
  EXPECT_NE(g.err.find("CULLNET_GEMM: unknown value 'packed' (expected eigen or eigen_product)"),
            std::string::npos)
      << g.err;
}

}  // namespace
}  // namespace cullnet::test
