// pipeline/checkpoint.h: the Checkpointer both trainers use (save, and resume: load,
// check, apply, cut the log back), on a two-parameter "network" and a plain SGD.
#include "pipeline/checkpoint.h"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "tiny_dataset.h"

namespace cullnet::pipeline {
namespace {

namespace fs = std::filesystem;

// Two parameters and a buffer with an SGD over them, values set from `base`.
struct Toy {
  nn::Parameter w, b;
  nn::Tensor buffer;
  std::vector<nn::NamedTensor> tensors;
  nn::Sgd sgd;

  explicit Toy(float base) : sgd(make(base), nn::SgdOptions{}) {}

  std::vector<nn::NamedTensor>& make(float base) {
    w.init(nn::Shape{3, 2}, true);
    b.init(nn::Shape{3}, false);
    buffer = nn::Tensor(nn::Shape{4});
    for (int64_t i = 0; i < w.value.numel(); ++i) w.value[i] = base + static_cast<float>(i);
    for (int64_t i = 0; i < b.value.numel(); ++i) b.value[i] = -base - static_cast<float>(i);
    for (int64_t i = 0; i < buffer.numel(); ++i) buffer[i] = base * 2;
    tensors = {{"w", &w.value, &w}, {"b", &b.value, &b}, {"running", &buffer, nullptr}};
    return tensors;
  }
  // One SGD step with a fixed gradient, so that the momentum buffers are not zero.
  void step() {
    w.grad.fill(0.5f);
    b.grad.fill(-0.25f);
    sgd.step();
  }
};

const std::map<std::string, std::string> kNetwork = {{"arch", "toy"}, {"width", "0.25"}};

TrainRun run(uint64_t seed = 7, int64_t global_batch = 4,
             std::map<std::string, std::string> network = kNetwork) {
  return {"toy", seed, global_batch, std::move(network)};
}

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

class CheckpointerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = test::scratch_dir("checkpoint");
    ckpt_ = dir_ + "/out/ck.cnt";
    log_ = dir_ + "/out/log.jsonl";
  }
  void TearDown() override { fs::remove_all(dir_); }

  // A checkpoint at iteration 3 of a Toy(1) that took two steps, and a log of 5 lines
  // (the last one cut short, as by a kill).
  void write_checkpoint_and_log() {
    Toy a(1);
    Communicator comm(Communicator::Launch::kSingleProcess);
    const Checkpointer ck(ckpt_, log_, run(), true);
    TrainCounters c = ck.start(false, a.tensors, a.sgd, comm);
    a.step();
    a.step();
    c.epoch = 1, c.batch = 1, c.iteration = 3, c.stage = 2;
    ck.save(a.tensors, a.sgd, c);
    std::ofstream(log_) << "{\"iteration\":1}\n{\"iteration\":2}\n{\"iteration\":3}\n"
                           "{\"iteration\":4}\n{\"iterat";
  }

  std::string dir_, ckpt_, log_;
};

TEST_F(CheckpointerTest, ResumeRestoresWeightsStateCountersAndCutsTheLog) {
  write_checkpoint_and_log();
  Toy a(1);  // the same two steps again: what the resumed one must equal
  a.step();
  a.step();

  Toy b(5);  // other values everywhere
  Communicator comm(Communicator::Launch::kSingleProcess);
  const Checkpointer ck(ckpt_, log_, run(), true);
  const TrainCounters c = ck.start(true, b.tensors, b.sgd, comm);
  EXPECT_EQ(c.kind, "toy");
  EXPECT_EQ(c.seed, 7u);
  EXPECT_EQ(c.epoch, 1);
  EXPECT_EQ(c.batch, 1);
  EXPECT_EQ(c.iteration, 3);
  EXPECT_EQ(c.stage, 2);
  for (size_t t = 0; t < a.tensors.size(); ++t)
    for (int64_t i = 0; i < a.tensors[t].value->numel(); ++i)
      ASSERT_EQ((*b.tensors[t].value)[i], (*a.tensors[t].value)[i]) << a.tensors[t].name;
  EXPECT_EQ(b.sgd.step_count(), 2);
  // The momentum came back too: one more identical step stays identical.
  a.step();
  b.step();
  for (int64_t i = 0; i < a.w.value.numel(); ++i) ASSERT_EQ(b.w.value[i], a.w.value[i]);
  EXPECT_EQ(read_file(log_), "{\"iteration\":1}\n{\"iteration\":2}\n{\"iteration\":3}\n");
}

TEST_F(CheckpointerTest, FreshStartCountsFromZeroAndMakesTheFolderOnlyForTheWriter) {
  Toy a(1);
  Communicator comm(Communicator::Launch::kSingleProcess);
  const TrainCounters c =
      Checkpointer(ckpt_, log_, run(), false).start(false, a.tensors, a.sgd, comm);
  EXPECT_EQ(c.iteration, 0);
  EXPECT_EQ(c.kind, "toy");
  EXPECT_EQ(c.seed, 7u);
  EXPECT_FALSE(fs::exists(dir_ + "/out"));  // a non-writer rank makes nothing
  Checkpointer(ckpt_, log_, run(), false).save(a.tensors, a.sgd, c);
  EXPECT_FALSE(fs::exists(ckpt_));
  Checkpointer(ckpt_, log_, run(), true).start(false, a.tensors, a.sgd, comm);
  EXPECT_TRUE(fs::is_directory(dir_ + "/out"));
}

TEST_F(CheckpointerTest, ANonWriterReadsButLeavesTheLog) {
  write_checkpoint_and_log();
  const std::string log_before = read_file(log_);
  Toy b(5);
  Communicator comm(Communicator::Launch::kSingleProcess);
  EXPECT_EQ(Checkpointer(ckpt_, log_, run(), false).start(true, b.tensors, b.sgd, comm).iteration,
            3);
  EXPECT_EQ(read_file(log_), log_before);
}

// Each mismatch: std::invalid_argument naming the file and both values; nothing applied,
// the log untouched.
TEST_F(CheckpointerTest, ResumeRefusesAnotherRun) {
  write_checkpoint_and_log();
  const std::string log_before = read_file(log_);
  struct Case {
    TrainRun run;
    std::string says;
  };
  std::map<std::string, std::string> wider = kNetwork, other_arch = kNetwork, more = kNetwork;
  wider["width"] = "0.5";
  other_arch["arch"] = "kpn-darknet53";
  more["classes"] = "3";
  TrainRun other_kind = run();
  other_kind.kind = "cullnet";
  const std::vector<Case> cases = {
      {run(8), "checkpoint seed 7 differs from --seed 8"},
      {run(7, 8), "global batch 4, --batch is 8"},
      {run(7, 4, wider), "'width' is 0.25 in the checkpoint, 0.5 requested"},
      {run(7, 4, other_arch), "'arch' is toy in the checkpoint, kpn-darknet53 requested"},
      {run(7, 4, more), "'classes' is missing from the checkpoint"},
  };
  for (const Case& c : cases) {
    Toy b(5);
    Communicator comm(Communicator::Launch::kSingleProcess);
    try {
      Checkpointer(ckpt_, log_, c.run, true).start(true, b.tensors, b.sgd, comm);
      ADD_FAILURE() << "accepted: " << c.says;
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find(ckpt_), std::string::npos) << what;
      EXPECT_NE(what.find(c.says), std::string::npos) << what;
    }
    EXPECT_EQ(b.w.value[0], 5.f) << c.says;  // nothing applied
    EXPECT_EQ(read_file(log_), log_before) << c.says;
  }
  Toy b(5);
  Communicator comm(Communicator::Launch::kSingleProcess);
  try {
    Checkpointer(ckpt_, log_, other_kind, true).start(true, b.tensors, b.sgd, comm);
    ADD_FAILURE() << "accepted another trainer's checkpoint";
  } catch (const nn::FormatError& e) {
    EXPECT_NE(std::string(e.what()).find("a 'toy' checkpoint, expected 'cullnet'"),
              std::string::npos)
        << e.what();
  }
}

TEST_F(CheckpointerTest, ResumeWithoutACheckpointSaysSo) {
  Toy b(5);
  Communicator comm(Communicator::Launch::kSingleProcess);
  try {
    Checkpointer(ckpt_, log_, run(), true).start(true, b.tensors, b.sgd, comm);
    FAIL() << "resumed from nothing";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(ckpt_ + ": no checkpoint to resume from"),
              std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(fs::exists(dir_ + "/out"));
}

// A run killed inside save_tensor_file leaves "<checkpoint>.tmp-<pid>"; the next run's
// start removes it (and says so), whether it resumes or not, and leaves alone the
// temporary of a live process that is not this one and files that only look alike.
TEST_F(CheckpointerTest, StartRemovesTheTemporariesOfKilledRuns) {
  const pid_t dead = fork();
  ASSERT_GE(dead, 0);
  if (dead == 0) _exit(0);
  ASSERT_EQ(waitpid(dead, nullptr, 0), dead);  // reaped: no process has that pid now
  const std::string stale = ckpt_ + ".tmp-" + std::to_string(dead);
  const std::string live = ckpt_ + ".tmp-" + std::to_string(getppid());
  const std::string lookalike = ckpt_ + ".tmp-12x", other = ckpt_ + "2.tmp-" + std::to_string(dead);
  for (int resume = 0; resume < 2; ++resume) {
    fs::create_directories(fs::path(ckpt_).parent_path());
    for (const std::string& f : {stale, live, lookalike, other}) std::ofstream(f) << "partial";
    Toy a(1.f);
    Communicator comm(Communicator::Launch::kSingleProcess);
    const Checkpointer ck(ckpt_, log_, run(), true);
    if (resume) {
      TrainCounters c;
      c.kind = "toy";
      c.seed = 7;
      ck.save(a.tensors, a.sgd, c);
    }
    testing::internal::CaptureStderr();
    ck.start(resume == 1, a.tensors, a.sgd, comm);
    const std::string err = testing::internal::GetCapturedStderr();
    EXPECT_FALSE(fs::exists(stale)) << resume;
    EXPECT_NE(err.find("checkpoint: removed stale temporary " + stale + " (left by process " +
                       std::to_string(dead) + ", not running)"),
              std::string::npos)
        << err;
    EXPECT_TRUE(fs::exists(live) && fs::exists(lookalike) && fs::exists(other)) << resume;
    // A reader (a rank other than 0) removes nothing.
    std::ofstream(stale) << "partial";
    Checkpointer(ckpt_, log_, run(), false).start(false, a.tensors, a.sgd, comm);
    EXPECT_TRUE(fs::exists(stale));
    for (const std::string& f : {stale, live, lookalike, other}) fs::remove(f);
  }
}

TEST_F(CheckpointerTest, CountersWithoutAStageReadAsZero) {
  nn::TensorFile f;
  TrainCounters c;
  c.kind = "cullnet";
  c.iteration = 12;
  write_counters(f, c);
  EXPECT_EQ(f.metadata.count("train/stage"), 0u);
  EXPECT_EQ(read_counters(f, "f", "cullnet").stage, 0);
  f.metadata["train/stage"] = "two";
  EXPECT_THROW(read_counters(f, "f", "cullnet"), nn::FormatError);
}

}  // namespace
}  // namespace cullnet::pipeline
