// Bad input through the program itself: each case exits non-zero, says what is wrong
// naming the file or value, and leaves no output behind (no --out folder, no weights, an
// existing checkpoint and log untouched). And every sub-command's --help exits 0.
#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>

#include "cli_util.h"
#include "nn/models/network_file.h"

namespace cullnet::test {
namespace {

namespace fs = std::filesystem;

class CliErrors : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    root_ = cli_scratch_dir("errors");
    data_ = synth_cube_dataset(root_, 4);
    mesh_ = root_ + "/cube.obj";
    image_ = data_ + "/train/000001/rgb/000000.png";
    // Untrained networks of the smallest widths: enough for infer to run.
    nn::models::KpnConfig kc;
    kc.input_size = 64, kc.width = 1.0 / 32, kc.classes = 1;
    nn::models::KeypointProposalNet kpn(kc);
    kpn.init(1);
    kpn_ = root_ + "/kpn.cnt";
    nn::models::save_network(kpn_, kpn);
    nn::models::CullNetConfig cc;
    cc.input_size = 32, cc.width = 1.0 / 32;
    nn::models::CullNetResNet cull(cc);
    cull.init(1);
    cull_ = root_ + "/cullnet.cnt";
    nn::models::save_network(cull_, cull);
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }

  // Runs the program; expects a non-zero exit and every string of `named` in its stderr.
  static Outcome expect_failure(const std::vector<std::string>& args,
                                const std::vector<std::string>& named) {
    const Outcome o = run_cullnet(args, root_, "run");
    EXPECT_NE(o.exit_code, 0) << describe(args, o);
    EXPECT_EQ(o.signal, 0) << "crashed: " << describe(args, o);
    for (const auto& s : named)
      EXPECT_NE(o.err.find(s), std::string::npos)
          << "stderr does not name '" << s << "': " << describe(args, o);
    return o;
  }

  static std::vector<std::string> infer_args(const std::string& kpn, const std::string& camera,
                                             const std::string& image, const std::string& out) {
    return {"infer", "--kpn",    kpn,    "--cull", cull_, "--mesh",
            mesh_,   "--camera", camera, "--out",  out,   image};
  }
  static std::vector<std::string> train_kpn_args(const std::string& data, const std::string& out) {
    return {"train-kpn",    "--data", data,      "--out", out,         "--width", "0.03125",
            "--input-size", "64",     "--batch", "2",     "--workers", "1",       "--no-progress"};
  }

  // A copy of `path` cut to `bytes` (or with 4 bytes overwritten at `at` when at >= 0).
  static std::string damaged_copy(const std::string& path, const std::string& name, size_t bytes,
                                  int64_t at = -1) {
    std::string data = read_text(path);
    if (at >= 0) {
      EXPECT_LT(static_cast<size_t>(at) + 4, data.size());
      for (int i = 0; i < 4; ++i) data[static_cast<size_t>(at + i)] ^= 0x5a;
    } else {
      data.resize(bytes);
    }
    const std::string out = root_ + "/" + name;
    write_text(out, data);
    return out;
  }

  static std::string root_, data_, mesh_, image_, kpn_, cull_;
};
std::string CliErrors::root_, CliErrors::data_, CliErrors::mesh_, CliErrors::image_,
    CliErrors::kpn_, CliErrors::cull_;

const char* kCamera = "76.8,76.8,31.5,31.5";

TEST_F(CliErrors, InferRunsOnGoodInput) {
  // The baseline the failures below differ from in one thing each.
  const std::string out = root_ + "/infer_ok";
  const std::vector<std::string> args = infer_args(kpn_, kCamera, image_, out);
  const Outcome o = run_cullnet(args, root_, "run");
  ASSERT_EQ(o.exit_code, 0) << describe(args, o);
  EXPECT_TRUE(fs::exists(out + "/000000.json"));
  const auto j = nlohmann::json::parse(o.out);
  ASSERT_EQ(j.size(), 1u);
  EXPECT_EQ(j[0]["image"], image_);
}

// Two objects through `--object` (infer's --obj-id under eval's name): one entry per
// object and image, each with its id; an id count that does not match the meshes is
// refused, naming both spellings.
TEST_F(CliErrors, InferTakesSeveralObjectsById) {
  const std::string out = root_ + "/infer_objects";
  std::vector<std::string> args = infer_args(kpn_, kCamera, image_, out);
  args.pop_back();  // the image goes last again below
  for (const char* a : {"--mesh", mesh_.c_str(), "--object", "4", "--object", "9"})
    args.push_back(a);
  args.push_back(image_);
  const Outcome o = run_cullnet(args, root_, "objects");
  ASSERT_EQ(o.exit_code, 0) << describe(args, o);
  const auto j = nlohmann::json::parse(o.out);
  ASSERT_EQ(j.size(), 1u);
  ASSERT_EQ(j[0]["objects"].size(), 2u);
  EXPECT_EQ(j[0]["objects"][0]["obj_id"], 4);
  EXPECT_EQ(j[0]["objects"][1]["obj_id"], 9);
  std::vector<std::string> one = infer_args(kpn_, kCamera, image_, root_ + "/infer_one_id");
  one.pop_back();
  for (const char* a : {"--mesh", mesh_.c_str(), "--object", "4"}) one.push_back(a);
  one.push_back(image_);
  expect_failure(one, {"--obj-id/--object given 1 times for 2 --mesh"});
}

TEST_F(CliErrors, InferMissingImage) {
  const std::string out = root_ + "/infer_missing";
  const std::string missing = root_ + "/no-such-image.png";
  // The good image first: nothing is written for it either, all are checked up front.
  std::vector<std::string> args = infer_args(kpn_, kCamera, image_, out);
  args.push_back(missing);
  expect_failure(args, {missing, "not found"});
  EXPECT_FALSE(fs::exists(out));
}

TEST_F(CliErrors, InferUnreadableImage) {
  const std::string out = root_ + "/infer_unreadable";
  const std::string bad = root_ + "/not-a-png.png";
  write_text(bad, "this is not an image\n");
  expect_failure(infer_args(kpn_, kCamera, bad, out), {bad});
  EXPECT_FALSE(fs::exists(out + "/not-a-png.json"));
}

TEST_F(CliErrors, InferTruncatedOrCorruptWeights) {
  const size_t size = fs::file_size(kpn_);
  struct Case {
    std::string file;
    std::string says;
  };
  const std::vector<Case> cases = {
      {damaged_copy(kpn_, "kpn_empty.cnt", 0), "kpn_empty.cnt"},
      {damaged_copy(kpn_, "kpn_head.cnt", 16), "truncated"},
      {damaged_copy(kpn_, "kpn_half.cnt", size / 2), "truncated"},
      {damaged_copy(kpn_, "kpn_short.cnt", size - 1), "kpn_short.cnt"},
      // One flipped word in the tensor data, one in the header's directory.
      {damaged_copy(kpn_, "kpn_data.cnt", size, static_cast<int64_t>(size) - 64), "checksum"},
      {damaged_copy(kpn_, "kpn_dir.cnt", size, 200), "kpn_dir.cnt"},
      {root_ + "/no-such-weights.cnt", "no-such-weights.cnt"},
      // The right container, the wrong network.
      {cull_, "not the keypoint proposal network"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.file);
    const std::string out = root_ + "/infer_weights";
    expect_failure(infer_args(c.file, kCamera, image_, out), {c.file, c.says});
    EXPECT_FALSE(fs::exists(out));
  }
  // A damaged CullNet file is named as well.
  const std::string cull_half = damaged_copy(cull_, "cull_half.cnt", fs::file_size(cull_) / 2);
  std::vector<std::string> args = infer_args(kpn_, kCamera, image_, root_ + "/infer_cull");
  args[4] = cull_half;
  expect_failure(args, {cull_half, "truncated"});
  EXPECT_FALSE(fs::exists(root_ + "/infer_cull"));
}

TEST_F(CliErrors, BadCameraString) {
  for (const std::string camera :
       {"76.8,76.8,31.5", "76.8,x,31.5,31.5", "0,76.8,31.5,31.5", "76.8,76.8,31.5,31.5,1", ""}) {
    SCOPED_TRACE(camera);
    const std::string out = root_ + "/infer_camera";
    expect_failure(infer_args(kpn_, camera, image_, out), {"camera", "'" + camera + "'"});
    EXPECT_FALSE(fs::exists(out));
  }
  // synth's --camera too.
  const std::string out = root_ + "/synth_camera";
  expect_failure({"synth", "--mesh", mesh_, "--out", out, "--count", "1", "--camera", "1,2,x,4"},
                 {"--camera", "1,2,x,4"});
  EXPECT_FALSE(fs::exists(out));
}

// --zoom takes auto, off or a share in (0, 1]; anything else is named and nothing is
// written. A share runs (the untrained KPN's window is wherever its best cell points).
TEST_F(CliErrors, InferZoomValues) {
  for (const std::string zoom : {"1.5", "-0.1", "big"}) {
    SCOPED_TRACE(zoom);
    const std::string out = root_ + "/infer_zoom_bad";
    std::vector<std::string> args = infer_args(kpn_, kCamera, image_, out);
    args.insert(args.end(), {"--zoom", zoom});
    expect_failure(args, {"zoom", "'" + zoom + "'"});
    EXPECT_FALSE(fs::exists(out));
  }
  for (const std::string zoom : {"auto", "off", "0.3"}) {
    SCOPED_TRACE(zoom);
    std::vector<std::string> args = infer_args(kpn_, kCamera, image_, root_ + "/infer_zoom");
    args.insert(args.end(), {"--zoom", zoom, "--max-zoom", "2"});
    const Outcome o = run_cullnet(args, root_, "zoom_" + zoom);
    EXPECT_EQ(o.exit_code, 0) << describe(args, o);
  }
  // Shift views: 1 (off) to 9.
  for (const std::string views : {"0", "10"}) {
    SCOPED_TRACE(views);
    const std::string out = root_ + "/infer_views_bad";
    std::vector<std::string> args = infer_args(kpn_, kCamera, image_, out);
    args.insert(args.end(), {"--shift-views", views});
    expect_failure(args, {"--shift-views", views});
    EXPECT_FALSE(fs::exists(out));
  }
  for (const std::string views : {"1", "9"}) {
    SCOPED_TRACE(views);
    std::vector<std::string> args = infer_args(kpn_, kCamera, image_, root_ + "/infer_views");
    args.insert(args.end(), {"--shift-views", views});
    const Outcome o = run_cullnet(args, root_, "views_" + views);
    EXPECT_EQ(o.exit_code, 0) << describe(args, o);
  }
}

TEST_F(CliErrors, MalformedLabelsForTrainKpn) {
  const std::string gt_rel = "/train/000001/scene_gt.json";
  const std::string good = read_text(data_ + gt_rel);
  nlohmann::json gt = nlohmann::json::parse(good);
  const std::string first = gt.begin().key();
  nlohmann::json short_rotation = gt, no_translation = gt, not_a_number = gt;
  short_rotation[first][0]["cam_R_m2c"].erase(0);
  no_translation[first][0].erase("cam_t_m2c");
  not_a_number[first][0]["obj_id"] = "one";
  struct Case {
    std::string name, text, says;
  };
  const std::vector<Case> cases = {
      {"cut", good.substr(0, good.size() / 2), "not valid JSON"},
      {"rotation", short_rotation.dump(), "cam_R_m2c"},
      {"translation", no_translation.dump(), "cam_t_m2c"},
      {"obj_id", not_a_number.dump(), "obj_id"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string data = root_ + "/bad_labels_" + c.name;
    fs::remove_all(data);
    fs::copy(data_, data, fs::copy_options::recursive);
    write_text(data + gt_rel, c.text);
    const std::string out = root_ + "/train_bad_labels";
    fs::remove_all(out);
    if (c.name == "cut") {  // a file that does not parse: an error naming it, nothing written
      expect_failure(train_kpn_args(data, out), {data + gt_rel, c.says});
      EXPECT_FALSE(fs::exists(out));
      continue;
    }
    // A bad instance is skipped and reported (file, key), and the rest of the split trains
    // (real BOP data is imperfect: one bad entry must not stop a run).
    std::vector<std::string> args = train_kpn_args(data, out);
    args.insert(args.end(), {"--max-iterations", "2"});
    const Outcome o = run_cullnet(args, root_, "run");
    EXPECT_EQ(o.exit_code, 0) << describe(args, o);
    for (const std::string& s : {data + gt_rel, c.says, std::string("skipped")})
      EXPECT_NE(o.err.find(s), std::string::npos) << "stderr does not name '" << s << "'";
  }
}

// --init: a file of the other network, or no weights file at all, is named and nothing is
// written; --init with --init-backbone is refused. A KPN file starts a KPN.
TEST_F(CliErrors, TrainInitFromTheWrongFile) {
  const std::string out = root_ + "/train_init";
  fs::remove_all(out);
  std::vector<std::string> args = train_kpn_args(data_, out);
  args.insert(args.end(), {"--init", cull_});
  expect_failure(args, {cull_, "arch 'cullnet-resnet50-gn'"});
  EXPECT_FALSE(fs::exists(out));
  args = train_kpn_args(data_, out);
  args.insert(args.end(), {"--init", data_ + "/camera.json"});
  expect_failure(args, {data_ + "/camera.json"});
  EXPECT_FALSE(fs::exists(out));
  args = train_kpn_args(data_, out);
  args.insert(args.end(), {"--init", kpn_, "--init-backbone", kpn_});
  expect_failure(args, {"excludes"});
  EXPECT_FALSE(fs::exists(out));
  expect_failure({"train-cull", "--data", data_, "--kpn", kpn_, "--out", out, "--width", "0.03125",
                  "--patch-size", "32", "--no-progress", "--init", kpn_},
                 {kpn_, "arch 'kpn-darknet53'"});
  EXPECT_FALSE(fs::exists(out));

  args = train_kpn_args(data_, out);
  args.insert(args.end(), {"--init", kpn_, "--max-iterations", "1"});
  const Outcome o = run_cullnet(args, root_, "run");
  EXPECT_EQ(o.exit_code, 0) << describe(args, o);
  EXPECT_NE(o.err.find("started from " + kpn_), std::string::npos) << o.err;
}

TEST_F(CliErrors, TrainKpnResumeFromADamagedCheckpoint) {
  // A run stopped after 3 steps leaves a checkpoint (step 2) and a log, no weights.
  const std::string out = root_ + "/resume_damaged";
  std::vector<std::string> args = train_kpn_args(data_, out);
  args.insert(args.end(), {"--checkpoint-every", "2", "--max-iterations", "3"});
  const Outcome first = run_cullnet(args, root_, "run");
  ASSERT_EQ(first.exit_code, 0) << describe(args, first);
  const std::string ckpt = out + "/kpn_checkpoint.cnt", log = out + "/kpn_log.jsonl";
  const std::string good = read_text(ckpt), good_log = read_text(log);
  ASSERT_FALSE(good.empty());

  std::vector<std::string> resume = train_kpn_args(data_, out);
  resume.push_back("--resume");
  struct Case {
    std::string name, bytes, says;
  };
  std::string flipped = good;
  for (size_t i = good.size() - 40; i < good.size() - 36; ++i) flipped[i] ^= 0x5a;
  const std::vector<Case> cases = {
      {"empty", "", "kpn_checkpoint.cnt"},
      {"half", good.substr(0, good.size() / 2), "truncated"},
      {"one byte short", good.substr(0, good.size() - 1), "kpn_checkpoint.cnt"},
      {"flipped", flipped, "checksum"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    write_text(ckpt, c.bytes);
    expect_failure(resume, {ckpt, c.says});
    EXPECT_EQ(read_text(ckpt), c.bytes) << "the damaged checkpoint was rewritten";
    EXPECT_EQ(read_text(log), good_log) << "the log was changed";
    EXPECT_FALSE(fs::exists(out + "/kpn.cnt"));
  }

  // An intact checkpoint of other settings: named key and both values.
  write_text(ckpt, good);
  std::vector<std::string> wider = resume;
  wider[6] = "0.0625";  // --width
  expect_failure(wider, {ckpt, "'width' is 0.03125 in the checkpoint, 0.0625 requested"});
  std::vector<std::string> seeded = resume;
  seeded.insert(seeded.end(), {"--seed", "7"});
  expect_failure(seeded, {ckpt, "seed 1 differs from --seed 7"});
  std::vector<std::string> batch = resume;
  batch[10] = "4";  // --batch
  expect_failure(batch, {ckpt, "global batch 2, --batch is 4"});
  EXPECT_EQ(read_text(ckpt), good);
  EXPECT_EQ(read_text(log), good_log);

  // Nothing to resume from: named, and no output folder made.
  const std::string none = root_ + "/resume_nothing";
  std::vector<std::string> fresh = train_kpn_args(data_, none);
  fresh.push_back("--resume");
  expect_failure(fresh, {none + "/kpn_checkpoint.cnt", "no checkpoint to resume from"});
  EXPECT_FALSE(fs::exists(none));
}

TEST_F(CliErrors, UnknownOptionOrSubCommand) {
  const std::string out = root_ + "/unknown_option";
  std::vector<std::string> args = train_kpn_args(data_, out);
  args.insert(args.end(), {"--no-such-option", "3"});
  expect_failure(args, {"--no-such-option"});
  EXPECT_FALSE(fs::exists(out));
  std::vector<std::string> misspelt = infer_args(kpn_, kCamera, image_, out);
  misspelt.insert(misspelt.end(), {"--kpm", kpn_});
  expect_failure(misspelt, {"--kpm"});
  std::vector<std::string> not_a_number = train_kpn_args(data_, out);
  not_a_number[10] = "two";  // --batch
  expect_failure(not_a_number, {"--batch", "two"});
  EXPECT_FALSE(fs::exists(out));
  expect_failure({"trian-kpn", "--data", data_}, {"trian-kpn"});
  expect_failure({}, {"subcommand"});
}

// The sub-commands `cullnet --help` lists.
std::vector<std::string> list_sub_commands(const std::string& help) {
  std::vector<std::string> names;
  std::istringstream in(help);
  std::string line;
  bool in_list = false;
  while (std::getline(in, line)) {
    if (line.rfind("Subcommands:", 0) == 0 || line.rfind("SUBCOMMANDS:", 0) == 0) {
      in_list = true;
      continue;
    }
    if (!in_list) continue;
    if (line.size() < 3 || line[0] != ' ' || line[2] == ' ') continue;  // not a name line
    std::istringstream words(line);
    std::string name;
    words >> name;
    names.push_back(name);
  }
  return names;
}

TEST_F(CliErrors, HelpOfEverySubCommandExitsZero) {
  const Outcome top = run_cullnet({"--help"}, root_, "help");
  ASSERT_EQ(top.exit_code, 0) << top.err;
  const std::vector<std::string> names = list_sub_commands(top.out);
  // The ones this project documents must be among them (the list parse works).
  const std::set<std::string> listed(names.begin(), names.end());
  for (const char* expected :
       {"train-kpn", "train-cull", "infer", "eval", "bias", "synth", "info", "forward"})
    EXPECT_TRUE(listed.count(expected)) << expected << " missing from:\n" << top.out;
  for (const auto& name : names) {
    SCOPED_TRACE(name);
    const Outcome o = run_cullnet({name, "--help"}, root_, "help");
    EXPECT_EQ(o.exit_code, 0) << describe({name, "--help"}, o);
    EXPECT_NE(o.out.find(name), std::string::npos) << o.out;
    EXPECT_NE(o.out.find("--help"), std::string::npos) << o.out;
  }
}

}  // namespace
}  // namespace cullnet::test
