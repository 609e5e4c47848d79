// The process-wide switches (nn/switches.h): one parser and one error format for all, the
// environment read once, the program's override and where the value in force came from;
// and that each switch's values map onto the settings of the code it switches.
#include "nn/switches.h"

#include <gtest/gtest.h>
#include <stdlib.h>

#include <stdexcept>
#include <string>

#include "nn/kernels/conv_algorithm.h"
#include "nn/kernels/gemm.h"
#include "nn/layers/conv_bn_act.h"

namespace cullnet::test {
namespace {

using nn::Switch;
using nn::SwitchSource;

// The message of the std::invalid_argument that fn throws ("" if it throws none).
template <class Fn>
std::string invalid_argument_of(Fn&& fn) {
  try {
    fn();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(Switches, ParserNamesTheVariableAndTheAcceptedValues) {
  EXPECT_EQ(nn::parse_switch("CULLNET_X", "b", {"a", "b", "c"}), 1);
  EXPECT_EQ(invalid_argument_of([] {
              nn::parse_switch("CULLNET_X", "B", {"a", "b", "c"});
            }),
            "CULLNET_X: unknown value 'B' (expected a, b or c)");
  EXPECT_EQ(invalid_argument_of([] {
              nn::parse_switch("CULLNET_X", "", {"on", "off"});
            }),
            "CULLNET_X: unknown value '' (expected on or off)");
}

TEST(Switches, EnvironmentThenProgramOverride) {
  ::unsetenv("CULLNET_TEST_UNSET");
  const Switch unset("CULLNET_TEST_UNSET", {"a", "b"});
  EXPECT_EQ(unset.value(), "a");
  EXPECT_EQ(unset.source(), SwitchSource::Default);

  ::setenv("CULLNET_TEST_EMPTY", "", 1);
  const Switch empty("CULLNET_TEST_EMPTY", {"a", "b"});
  EXPECT_EQ(empty.value(), "a");
  EXPECT_EQ(empty.source(), SwitchSource::Default);

  ::setenv("CULLNET_TEST_SET", "c", 1);
  Switch s("CULLNET_TEST_SET", {"a", "b", "c"});
  EXPECT_EQ(s.index(), 2);
  EXPECT_EQ(s.source(), SwitchSource::Environment);
  ::setenv("CULLNET_TEST_SET", "a", 1);  // read once: later changes are not seen
  EXPECT_EQ(s.value(), "c");
  s.set(1);
  EXPECT_EQ(s.value(), "b");
  EXPECT_EQ(s.source(), SwitchSource::Program);
  EXPECT_THROW(s.set(3), std::invalid_argument);
  s.clear();
  EXPECT_EQ(s.value(), "c");
  EXPECT_EQ(s.source(), SwitchSource::Environment);
  EXPECT_STREQ(nn::to_string(SwitchSource::Environment), "environment");
}

TEST(Switches, BadEnvironmentValueIsAnErrorOnEveryUse) {
  ::setenv("CULLNET_TEST_BAD", "fast", 1);
  Switch s("CULLNET_TEST_BAD", {"auto", "slow"});
  const std::string expected = "CULLNET_TEST_BAD: unknown value 'fast' (expected auto or slow)";
  EXPECT_EQ(invalid_argument_of([&] { s.index(); }), expected);
  EXPECT_EQ(invalid_argument_of([&] { s.source(); }), expected);
  s.set(1);  // the program's choice needs no environment
  EXPECT_EQ(s.value(), "slow");
  s.clear();
  EXPECT_EQ(invalid_argument_of([&] { s.value(); }), expected);
}

TEST(Switches, ValuesMapOntoWhatTheySwitch) {
  const std::vector<Switch*> all = nn::all_switches();
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0]->variable(), "CULLNET_CONV_ALGO");
  EXPECT_EQ(all[1]->variable(), "CULLNET_GEMM");
  EXPECT_EQ(all[2]->variable(), "CULLNET_FUSED_NORM");

  Switch& conv = nn::conv_algo_switch();
  for (int i = 0; i < static_cast<int>(conv.values().size()); ++i) {
    conv.set(i);
    EXPECT_EQ(nn::to_string(nn::default_conv_algorithm()), conv.values()[i]);
  }
  nn::set_default_conv_algorithm(nn::ConvAlgorithm::Im2col);
  EXPECT_EQ(conv.value(), "im2col");
  EXPECT_EQ(conv.source(), SwitchSource::Program);
  nn::set_default_conv_algorithm(nn::ConvAlgorithm::Default);
  EXPECT_NE(conv.source(), SwitchSource::Program);

  Switch& gemm = nn::gemm_switch();
  for (int i = 0; i < static_cast<int>(gemm.values().size()); ++i) {
    gemm.set(i);
    EXPECT_EQ(nn::to_string(nn::default_gemm_kernel()), gemm.values()[i]);
  }
  gemm.clear();

  Switch& fused = nn::fused_norm_switch();
  fused.set(1);
  EXPECT_EQ(fused.value(), "off");
  EXPECT_FALSE(nn::fused_norm_default());
  EXPECT_FALSE(nn::ConvBnAct({4, 4, 3, 1, 1, true, 0.1f}).fused_norm());
  fused.set(0);
  EXPECT_TRUE(nn::fused_norm_default());
  EXPECT_TRUE(nn::ConvBnAct({4, 4, 3, 1, 1, true, 0.1f}).fused_norm());
  fused.clear();
}

}  // namespace
}  // namespace cullnet::test
