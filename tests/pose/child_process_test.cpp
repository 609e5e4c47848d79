#include "pose/child_process.h"

#include <gtest/gtest.h>
#include <omp.h>
#include <unistd.h>

#include <cstdlib>
#include <stdexcept>
#include <string>

namespace cullnet::pose {
namespace {

// The message of run_in_child's error, or "" when it returned.
std::string error_of(const std::function<std::string()>& work, const ChildOptions& o = {}) {
  try {
    run_in_child(work, "parse 'x.obj'", o);
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

TEST(ChildProcess, ReturnsTheWorksBytes) {
  std::string big(3 << 16, '\0');  // more than one pipe buffer, with NUL bytes
  for (size_t i = 0; i < big.size(); ++i) big[i] = static_cast<char>(i * 7);
  EXPECT_EQ(run_in_child([&]() { return big; }, "w"), big);
  EXPECT_EQ(run_in_child([]() { return std::string(); }, "w"), "");
}

TEST(ChildProcess, PassesTheWorksExceptionBack) {
  EXPECT_EQ(error_of([]() -> std::string { throw std::runtime_error("bad face 3 in 'x.obj'"); }),
            "bad face 3 in 'x.obj'");
}

// What assimp has done on bad files (docs/robustness.md): abort, crash, hang. Each costs
// only the child; the error names the work and what happened.
TEST(ChildProcess, ACrashOrHangOfTheWorkIsAnError) {
  const std::string aborted = error_of([]() -> std::string { std::abort(); });
  EXPECT_NE(aborted.find("parse 'x.obj'"), std::string::npos) << aborted;
  EXPECT_NE(aborted.find("crashed with signal 6"), std::string::npos) << aborted;

  const std::string exited = error_of([]() -> std::string { ::_exit(0); });
  EXPECT_NE(exited.find("without a result"), std::string::npos) << exited;

  ChildOptions quick;
  quick.timeout_seconds = 0.3;
  const std::string hung = error_of(
      []() -> std::string {
        for (;;) ::pause();
      },
      quick);
  EXPECT_NE(hung.find("did not finish within"), std::string::npos) << hung;

  ChildOptions small;
  small.max_output_bytes = 1000;
  const std::string large = error_of([]() { return std::string(5000, 'a'); }, small);
  EXPECT_NE(large.find("more than 1000 bytes"), std::string::npos) << large;
  EXPECT_EQ(error_of([]() { return std::string(1000, 'a'); }, small), "");
}

// Called from inside an OpenMP parallel region's threads' process (the trainers load meshes
// after their thread pool exists): the child runs, and the pool still works afterwards.
TEST(ChildProcess, WorksInAProcessWithAThreadPool) {
  int sum = 0;
#pragma omp parallel for reduction(+ : sum) num_threads(2)
  for (int i = 0; i < 100; ++i) sum += i;
  EXPECT_EQ(sum, 4950);
  EXPECT_EQ(run_in_child([]() { return std::string("ok"); }, "w"), "ok");
  sum = 0;
#pragma omp parallel for reduction(+ : sum) num_threads(2)
  for (int i = 0; i < 100; ++i) sum += i;
  EXPECT_EQ(sum, 4950);
}

}  // namespace
}  // namespace cullnet::pose
