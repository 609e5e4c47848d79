// A training run killed with SIGKILL and resumed with --resume continues exactly as a
// run that was never interrupted (pipeline/train_kpn.h, train_cull.h): through the
// program itself, on a dataset made by `cullnet synth`. The kill lands wherever the
// process is once its log shows an iteration past a checkpoint (possibly inside a
// checkpoint write: the atomic save must leave the previous one intact).
#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>

#include "cli_util.h"
#include "nn/io/tensor_file.h"
#include "pipeline/checkpoint.h"

namespace cullnet::test {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// The complete lines of a JSONL log (a line cut by a kill is skipped).
std::vector<json> read_log(const std::string& path) {
  std::vector<json> rows;
  std::istringstream in(read_text(path));
  std::string line;
  while (std::getline(in, line)) {
    try {
      rows.push_back(json::parse(line));
    } catch (const json::exception&) {
    }
  }
  return rows;
}

// Every field of every line equal, bit for bit (JSON numbers are written round-trip
// exact), except the timing fields.
void expect_same_log(const std::string& expected_path, const std::string& actual_path) {
  const std::vector<json> expected = read_log(expected_path), actual = read_log(actual_path);
  ASSERT_EQ(actual.size(), expected.size()) << actual_path;
  for (size_t i = 0; i < expected.size(); ++i) {
    json e = expected[i], a = actual[i];
    for (const char* timing : {"images_per_s", "step_s", "allreduce_s"}) {
      e.erase(timing);
      a.erase(timing);
    }
    ASSERT_EQ(a, e) << "log line " << i + 1 << " of " << actual_path;
  }
}

// Same metadata, same tensor names, shapes and values, bit for bit.
void expect_same_tensor_file(const std::string& expected_path, const std::string& actual_path) {
  const nn::TensorFile e = nn::load_tensor_file(expected_path);
  const nn::TensorFile a = nn::load_tensor_file(actual_path);
  EXPECT_EQ(a.metadata, e.metadata) << actual_path;
  ASSERT_EQ(a.tensors.size(), e.tensors.size()) << actual_path;
  for (size_t t = 0; t < e.tensors.size(); ++t) {
    ASSERT_EQ(a.tensors[t].first, e.tensors[t].first);
    ASSERT_EQ(a.tensors[t].second.shape(), e.tensors[t].second.shape()) << e.tensors[t].first;
    for (int64_t i = 0; i < e.tensors[t].second.numel(); ++i)
      ASSERT_EQ(a.tensors[t].second[i], e.tensors[t].second[i])
          << e.tensors[t].first << " [" << i << "] of " << actual_path;
  }
}

// The largest iteration among the complete lines of the log (0: none yet).
int64_t last_logged(const std::string& path) {
  int64_t last = 0;
  for (const json& row : read_log(path)) last = std::max(last, row.at("iteration").get<int64_t>());
  return last;
}

// The iteration of a checkpoint file (0: none yet). It is replaced by rename, so a
// reader sees either the old file or the new one, never a half-written one.
int64_t checkpoint_iteration(const std::string& path, const std::string& kind) {
  if (!fs::exists(path)) return 0;
  return pipeline::read_counters(nn::load_tensor_file(path), path, kind).iteration;
}

struct Trainer {
  std::string command;     // "train-kpn"
  std::string checkpoint;  // file names in --out
  std::string weights;
  std::string log;
  std::string kind;  // train/kind of the checkpoint
};

class KillResume : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = cli_scratch_dir("kill_resume");
    data_ = synth_cube_dataset(root_, 8);
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }

  // Runs `args` (with --out <root>/<name>) to the end; fails the test on a non-zero exit.
  static void run_to_end(std::vector<std::string> args, const std::string& name) {
    args.insert(args.end(), {"--out", root_ + "/" + name});
    const Outcome o = run_cullnet(args, root_, name);
    ASSERT_EQ(o.exit_code, 0) << describe(args, o);
  }

  // The whole check: an uninterrupted run into `full`, a run into `killed` stopped by
  // SIGKILL once its log passes `kill_after` (an iteration after a checkpoint), resumed,
  // and every log line, the final weights and the final checkpoint compared.
  static void check_kill_and_resume(const Trainer& tr, const std::vector<std::string>& args,
                                    int64_t kill_after) {
    run_to_end(args, tr.command + "_full");
    const std::string full = root_ + "/" + tr.command + "_full";
    const int64_t total = last_logged(full + "/" + tr.log);
    ASSERT_GT(total, kill_after + 4) << "the run is too short to be killed in the middle";

    const std::string killed = root_ + "/" + tr.command + "_killed";
    std::vector<std::string> kargs = args;
    kargs.insert(kargs.end(), {"--out", killed});
    // Polls the log; once it is past `kill_after`, freezes the process (SIGSTOP) and kills
    // it only if its log holds steps after its checkpoint, so that the resumed run must
    // cut the log back and redo them; otherwise lets it go on (SIGCONT) and tries again.
    int64_t seen = 0, at_checkpoint = 0;
    {
      Child child(kargs, root_ + "/killed.out", root_ + "/killed.err");
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(300);
      bool killed_it = false;
      while (!killed_it && child.running() && std::chrono::steady_clock::now() < deadline) {
        if (last_logged(killed + "/" + tr.log) > kill_after && child.stop()) {
          seen = last_logged(killed + "/" + tr.log);
          at_checkpoint = checkpoint_iteration(killed + "/" + tr.checkpoint, tr.kind);
          if (at_checkpoint > 0 && seen > at_checkpoint) {
            child.kill(SIGKILL);
            killed_it = true;
            break;
          }
          child.resume();
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
      }
      ASSERT_TRUE(killed_it) << "the run ended (or timed out) before the kill, at " << seen
                             << " of " << total << " iterations:\n"
                             << child.err();
      const int status = child.wait();
      ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL);
    }
    // What the kill left: a complete checkpoint from no later than the last logged
    // iteration, no final weights (a killed run writes nothing more).
    const int64_t at_kill = last_logged(killed + "/" + tr.log);
    EXPECT_EQ(at_kill, seen);
    EXPECT_FALSE(fs::exists(killed + "/" + tr.weights));
    const pipeline::TrainCounters ck = pipeline::read_counters(
        nn::load_tensor_file(killed + "/" + tr.checkpoint), tr.checkpoint, tr.kind);
    EXPECT_EQ(ck.iteration, at_checkpoint);
    std::printf(
        "%s: killed at logged iteration %lld, resuming from checkpoint iteration %lld "
        "of %lld\n",
        tr.command.c_str(), static_cast<long long>(at_kill), static_cast<long long>(at_checkpoint),
        static_cast<long long>(total));

    std::vector<std::string> rargs = kargs;
    rargs.push_back("--resume");
    const Outcome o = run_cullnet(rargs, root_, tr.command + "_resumed");
    ASSERT_EQ(o.exit_code, 0) << describe(rargs, o);

    // The log: lines 1..total once each (the killed run's lines after the checkpoint
    // rewritten), equal to the uninterrupted run's; then the same weights and checkpoint.
    expect_same_log(full + "/" + tr.log, killed + "/" + tr.log);
    expect_same_tensor_file(full + "/" + tr.weights, killed + "/" + tr.weights);
    expect_same_tensor_file(full + "/" + tr.checkpoint, killed + "/" + tr.checkpoint);
  }

  static std::vector<std::string> kpn_args() {
    // 8 images, batch 2: 4 steps per epoch, 3 + 3 epochs = 24 steps; checkpoints every 3
    // steps and at each epoch end, so the kill (after step 7) resumes mid-epoch.
    return {"train-kpn", "--data",
            data_,       "--width",
            "0.03125",   "--input-size",
            "64",        "--batch",
            "2",         "--epochs-stage1",
            "3",         "--epochs-stage2",
            "3",         "--lr",
            "0.01",      "--seed",
            "3",         "--workers",
            "1",         "--checkpoint-every",
            "3",         "--no-progress"};
  }

  static std::string root_, data_;
};
std::string KillResume::root_, KillResume::data_;

TEST_F(KillResume, TrainKpnGivesTheUninterruptedLossesAndWeights) {
  check_kill_and_resume({"train-kpn", "kpn_checkpoint.cnt", "kpn.cnt", "kpn_log.jsonl", "kpn"},
                        kpn_args(), 7);
}

// `train-kpn --benchmark N`: the untimed steps (20 here, more than the first epoch's 4),
// then N timed ones, and one line with the loop's and the bare step's rates.
TEST_F(KillResume, TrainKpnBenchmarkTimesTheLoopAndTheBareStep) {
  std::vector<std::string> args = kpn_args();
  args.insert(args.end(), {"--benchmark", "3", "--out", root_ + "/benchmark"});
  const Outcome o = run_cullnet(args, root_, "benchmark");
  ASSERT_EQ(o.exit_code, 0) << describe(args, o);
  EXPECT_NE(o.out.find("train-kpn --benchmark: width 0.03125, input 64, batch 2, 1 threads, 1 "
                       "replicas: loop "),
            std::string::npos)
      << o.out;
  EXPECT_NE(o.out.find("over 3 steps), bare step "), std::string::npos) << o.out;
  EXPECT_EQ(last_logged(root_ + "/benchmark/kpn_log.jsonl"), 23);
  EXPECT_FALSE(fs::exists(root_ + "/benchmark/kpn.cnt")) << "a benchmark writes no weights";
}

TEST_F(KillResume, TrainCullGivesTheUninterruptedLossesAndWeights) {
  // CullNet on the proposals of a KPN trained here (too young for valid poses: the
  // poses come from the truth fallback, which is seeded like everything else).
  run_to_end(kpn_args(), "kpn_for_cull");
  // 8 images x (3 + 3) patches = 48 per epoch, batch 4: 12 steps per epoch, 3 epochs.
  const std::vector<std::string> args = {"train-cull",
                                         "--data",
                                         data_,
                                         "--kpn",
                                         root_ + "/kpn_for_cull/kpn.cnt",
                                         "--width",
                                         "0.03125",
                                         "--patch-size",
                                         "32",
                                         "--k",
                                         "3",
                                         "--batch",
                                         "4",
                                         "--epochs",
                                         "3",
                                         "--lr-step",
                                         "2",
                                         "--seed",
                                         "5",
                                         "--checkpoint-every",
                                         "5",
                                         "--no-progress"};
  check_kill_and_resume(
      {"train-cull", "cullnet_checkpoint.cnt", "cullnet.cnt", "cullnet_log.jsonl", "cullnet"}, args,
      11);
}

}  // namespace
}  // namespace cullnet::test
