// Tensor files: round trip, the documented byte layout, and every damaged-file case of
// weights_format.md giving its own error (these also run under ASan + UBSan).
#include "nn/io/tensor_file.h"

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <system_error>

#include "nn/io/crc32.h"
#include "tests/sanitized.h"

namespace cullnet::nn {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<uint8_t>;

Tensor iota_tensor(const Shape& shape, float start) {
  Tensor t(shape);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = start + 0.25f * static_cast<float>(i);
  return t;
}

Bytes read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), {});
}

void write_bytes(const fs::path& p, const Bytes& b) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

uint32_t get_u32(const Bytes& b, size_t at) {
  uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= uint32_t{b.at(at + i)} << (8 * i);
  return v;
}
uint64_t get_u64(const Bytes& b, size_t at) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= uint64_t{b.at(at + i)} << (8 * i);
  return v;
}
void set_u32(Bytes& b, size_t at, uint32_t v) {
  for (int i = 0; i < 4; ++i) b.at(at + i) = static_cast<uint8_t>(v >> (8 * i));
}
void set_u64(Bytes& b, size_t at, uint64_t v) {
  for (int i = 0; i < 8; ++i) b.at(at + i) = static_cast<uint8_t>(v >> (8 * i));
}

// Recomputes both checksums as weights_format.md defines them, so a test can damage a
// field and reach the check behind the checksums (an adversarial or buggy writer).
void refresh_checksums(Bytes& b) {
  if (b.size() < 68) return;
  const uint64_t d = get_u64(b, 16);
  if (d <= b.size() - 64) {
    uint32_t h = crc32_update_reference(0, b.data(), 60);
    h = crc32_update_reference(h, b.data() + 64, d);
    set_u32(b, 60, h);
  }
  set_u32(b, b.size() - 4, crc32_update_reference(0, b.data(), b.size() - 4));
}

size_t find_text(const Bytes& b, const std::string& s) {
  const auto it = std::search(b.begin(), b.end(), s.begin(), s.end());
  EXPECT_NE(it, b.end()) << s;
  return static_cast<size_t>(it - b.begin());
}

class TensorFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = (fs::temp_directory_path() / "cullnet-tensor-file-XXXXXX").string();
    ASSERT_NE(::mkdtemp(pattern.data()), nullptr);
    dir_ = pattern;
  }
  void TearDown() override { fs::remove_all(dir_); }

  // Two tensors named "aa" and "bb" (equal lengths, so one can be renamed to the other).
  TensorFile sample() const {
    TensorFile f;
    f.metadata = {{"arch", "test-net"}, {"width", "0.25"}};
    f.tensors.emplace_back("aa", iota_tensor({2, 3}, 1.f));
    f.tensors.emplace_back("bb", iota_tensor({5}, -3.f));
    return f;
  }
  std::string save_sample(const std::string& name = "s.cnt") const {
    const std::string p = (dir_ / name).string();
    save_tensor_file(p, sample());
    return p;
  }
  // Loads `b` from a file and returns the FormatError message ("" when it loads).
  // (A fresh file each time: truncating an existing one makes ext4 flush it, slowly.)
  std::string load_error(const Bytes& b) {
    const std::string p = (dir_ / ("damaged-" + std::to_string(damaged_++) + ".cnt")).string();
    write_bytes(p, b);
    std::string what;
    try {
      load_tensor_file(p);
    } catch (const FormatError& e) {
      what = e.what();
      EXPECT_EQ(what.rfind(p, 0), 0u) << "message must start with the file name: " << what;
    }
    fs::remove(p);
    return what;
  }
  std::vector<std::string> folder_entries() const {
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(dir_)) names.push_back(e.path().filename());
    std::sort(names.begin(), names.end());
    return names;
  }

  fs::path dir_;
  int damaged_ = 0;
};

void expect_same(const TensorFile& a, const TensorFile& b) {
  EXPECT_EQ(a.metadata, b.metadata);
  ASSERT_EQ(a.tensors.size(), b.tensors.size());
  for (size_t i = 0; i < a.tensors.size(); ++i) {
    EXPECT_EQ(a.tensors[i].first, b.tensors[i].first);
    const Tensor& x = a.tensors[i].second;
    const Tensor& y = b.tensors[i].second;
    ASSERT_EQ(x.shape(), y.shape()) << a.tensors[i].first;
    if (x.numel()) {
      EXPECT_EQ(std::memcmp(x.data(), y.data(), x.numel() * sizeof(float)), 0)
          << a.tensors[i].first;
    }
  }
}

TEST_F(TensorFileTest, RoundTripIsBitExactAndKeepsOrder) {
  TensorFile f;
  f.metadata = {{"arch", "kpn-darknet53"},
                {"width", "0.25"},
                {"empty", ""},
                {"text", std::string("any bytes \n\t\x01 ok", 17)}};
  f.tensors.emplace_back("z.last.first", iota_tensor({3}, 0.f));
  f.tensors.emplace_back("layers.0.conv.weight", iota_tensor({4, 3, 3, 3}, -1.f));
  f.tensors.emplace_back("a/b:c-d_e", iota_tensor({1, 7, 5}, 2.f));
  f.tensors.emplace_back("odd", iota_tensor({2, 1, 3, 5}, 9.f));
  f.tensors.emplace_back("no.elements", Tensor({3, 0}));
  Tensor special({6});
  special[0] = -0.f;
  special[1] = std::numeric_limits<float>::infinity();
  special[2] = std::numeric_limits<float>::quiet_NaN();
  special[3] = std::numeric_limits<float>::denorm_min();
  special[4] = std::numeric_limits<float>::max();
  special[5] = -1e-30f;
  f.tensors.emplace_back("special", special);
  const std::string p = (dir_ / "w.cnt").string();
  save_tensor_file(p, f);
  const TensorFile g = load_tensor_file(p);
  expect_same(f, g);
  EXPECT_EQ(g.find("odd")->shape(), Shape({2, 1, 3, 5}));
  EXPECT_EQ(g.find("absent"), nullptr);
  EXPECT_EQ(folder_entries(), std::vector<std::string>{"w.cnt"});  // no temporary left
}

TEST_F(TensorFileTest, EmptyFileRoundTrips) {
  const std::string p = (dir_ / "e.cnt").string();
  save_tensor_file(p, TensorFile{});
  const TensorFile g = load_tensor_file(p);
  EXPECT_TRUE(g.metadata.empty());
  EXPECT_TRUE(g.tensors.empty());
  EXPECT_EQ(read_bytes(p).size(), 64u + 4u);
}

TEST_F(TensorFileTest, BytesFollowTheDocumentedLayout) {
  const Bytes b = read_bytes(save_sample());
  const uint8_t magic[8] = {0x89, 'C', 'N', 'T', '\r', '\n', 0x1A, '\n'};
  ASSERT_EQ(std::memcmp(b.data(), magic, 8), 0);
  EXPECT_EQ(get_u32(b, 8), kTensorFileVersion);
  EXPECT_EQ(get_u32(b, 12), 0u);
  const uint64_t d = get_u64(b, 16), o = get_u64(b, 24), s = get_u64(b, 32);
  EXPECT_EQ(get_u32(b, 40), 2u);  // metadata entries
  EXPECT_EQ(get_u32(b, 44), 2u);  // tensors
  EXPECT_EQ(o % 64, 0u);
  EXPECT_EQ(o, (64 + d + 63) / 64 * 64);
  EXPECT_EQ(b.size(), o + s + 4);
  // Directory: "arch" first (keys ascending), then "width", then tensors in file order.
  size_t at = 64;
  EXPECT_EQ(get_u32(b, at), 4u);
  EXPECT_EQ(std::string(b.begin() + at + 4, b.begin() + at + 8), "arch");
  at += 8;
  EXPECT_EQ(get_u32(b, at), 8u);
  EXPECT_EQ(std::string(b.begin() + at + 4, b.begin() + at + 12), "test-net");
  at += 12;
  at += 4 + 5 + 4 + 4;            // "width" = "0.25"
  EXPECT_EQ(get_u32(b, at), 2u);  // name length of "aa"
  at += 4 + 2;
  EXPECT_EQ(get_u32(b, at), 0u);  // float32
  EXPECT_EQ(get_u32(b, at + 4), 2u);
  EXPECT_EQ(get_u64(b, at + 8), 2u);
  EXPECT_EQ(get_u64(b, at + 16), 3u);
  const uint64_t off_aa = get_u64(b, at + 24);
  EXPECT_EQ(off_aa, o);
  EXPECT_EQ(get_u64(b, at + 32), 6u * 4u);
  at += 40;
  at += 4 + 2 + 4 + 4 + 8;  // "bb", dtype, rank 1, dims
  const uint64_t off_bb = get_u64(b, at);
  EXPECT_EQ(off_bb, o + 64);  // 24 bytes of "aa" rounded up to 64
  EXPECT_EQ(get_u64(b, at + 8), 5u * 4u);
  EXPECT_EQ(at + 16, 64 + d);  // directory ends here
  float first_bb = 0;
  std::memcpy(&first_bb, b.data() + off_bb, 4);  // little-endian float32
  EXPECT_EQ(first_bb, -3.f);
  for (uint64_t i = off_aa + 24; i < off_bb; ++i) EXPECT_EQ(b[i], 0) << "padding at " << i;
  // Checksums, recomputed with the plain bit loop.
  uint32_t h = crc32_update_reference(0, b.data(), 60);
  h = crc32_update_reference(h, b.data() + 64, d);
  EXPECT_EQ(get_u32(b, 60), h);
  EXPECT_EQ(get_u32(b, b.size() - 4), crc32_update_reference(0, b.data(), b.size() - 4));
}

TEST_F(TensorFileTest, BadMagicIsNotOurFormat) {
  Bytes b = read_bytes(save_sample());
  b[1] = 'X';
  EXPECT_NE(load_error(b).find("not a cullnet tensor file (bad magic)"), std::string::npos);
  EXPECT_NE(load_error(Bytes{'h', 'e', 'l', 'l', 'o'}).find("bad magic"), std::string::npos);
  EXPECT_NE(load_error(Bytes{}).find("truncated"), std::string::npos);
}

TEST_F(TensorFileTest, UnsupportedVersion) {
  Bytes b = read_bytes(save_sample());
  set_u32(b, 8, 2);  // checked before the checksums: a later version may lay them out anew
  EXPECT_NE(load_error(b).find("unsupported version 2 (this build reads version 1)"),
            std::string::npos);
}

TEST_F(TensorFileTest, EveryTruncationIsReportedAndNeverReadsOutOfBounds) {
  const Bytes b = read_bytes(save_sample());
  for (size_t n = 0; n < b.size(); ++n) {
    const std::string e = load_error(Bytes(b.begin(), b.begin() + n));
    ASSERT_NE(e.find("truncated"), std::string::npos) << "length " << n << ": " << e;
  }
  Bytes longer = b;
  longer.push_back(0);
  EXPECT_NE(load_error(longer).find("1 unexpected bytes after the end"), std::string::npos);
}

TEST_F(TensorFileTest, ChecksumMismatchInDataAndInHeader) {
  const Bytes good = read_bytes(save_sample());
  Bytes b = good;
  const uint64_t o = get_u64(b, 24);
  b[o + 5] ^= 0x10;  // a bit of tensor "aa"
  EXPECT_NE(load_error(b).find("checksum mismatch"), std::string::npos);
  EXPECT_EQ(load_error(b).find("header"), std::string::npos) << load_error(b);
  b = good;
  b[find_text(b, "test-net")] = 'T';  // a metadata value
  EXPECT_NE(load_error(b).find("header checksum mismatch"), std::string::npos);
  b = good;
  b[b.size() - 1] ^= 1;  // the stored file checksum itself
  EXPECT_NE(load_error(b).find("checksum mismatch"), std::string::npos);
}

TEST_F(TensorFileTest, EverySingleByteChangeIsCaught) {
  const Bytes good = read_bytes(save_sample());
  ASSERT_EQ(load_error(good), "");
  for (size_t i = 0; i < good.size(); ++i) {
    Bytes b = good;
    b[i] ^= 0x5A;
    ASSERT_NE(load_error(b), "") << "byte " << i;
  }
}

TEST_F(TensorFileTest, DuplicateNamesAreRejected) {
  Bytes b = read_bytes(save_sample());
  const size_t at = find_text(b, "bb");
  b[at] = b[at + 1] = 'a';
  refresh_checksums(b);
  EXPECT_NE(load_error(b).find("duplicate tensor name 'aa'"), std::string::npos) << load_error(b);

  TensorFile f = sample();
  f.tensors.emplace_back("aa", Tensor({1}));
  EXPECT_THROW(save_tensor_file((dir_ / "dup.cnt").string(), f), std::invalid_argument);
  EXPECT_FALSE(fs::exists(dir_ / "dup.cnt"));
}

// Damaged fields behind valid checksums: each reaches its own check.
TEST_F(TensorFileTest, DamagedFieldsGiveSpecificErrors) {
  const Bytes good = read_bytes(save_sample());
  const size_t bb = find_text(good, "bb");  // name of tensor 1; dtype at +2
  const size_t dtype = bb + 2, rank = bb + 6, dim0 = bb + 10, offset = bb + 18, nbytes = bb + 26;
  struct Case {
    const char* what;
    std::function<void(Bytes&)> damage;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"absurd dimension", [&](Bytes& b) { set_u64(b, dim0, uint64_t{1} << 62); }, "absurd shape"},
      {"dimension past the data", [&](Bytes& b) { set_u64(b, dim0, 1000); }, "absurd shape"},
      {"int64 dtype", [&](Bytes& b) { set_u32(b, dtype, 1); }, "int64 (code 1) is reserved"},
      {"uint8 dtype", [&](Bytes& b) { set_u32(b, dtype, 2); }, "uint8 (code 2) is reserved"},
      {"unknown dtype", [&](Bytes& b) { set_u32(b, dtype, 77); }, "unknown dtype code 77"},
      {"rank 0", [&](Bytes& b) { set_u32(b, rank, 0); }, "rank 0 outside 1..4"},
      {"rank 5", [&](Bytes& b) { set_u32(b, rank, 5); }, "rank 5 outside 1..4"},
      {"wrong byte size", [&](Bytes& b) { set_u64(b, nbytes, 24); }, "does not match shape (5)"},
      {"misaligned offset", [&](Bytes& b) { set_u64(b, offset, get_u64(b, offset) + 4); },
       "the layout puts it at"},
      {"bad name", [&](Bytes& b) { b[bb] = ' '; }, "invalid name ' b'"},
      {"name too long", [&](Bytes& b) { set_u32(b, bb - 4, 100000); }, "name length 100000"},
      {"name past directory", [&](Bytes& b) { set_u32(b, bb - 4, 200); }, "directory ends inside"},
      {"absurd directory size", [&](Bytes& b) { set_u64(b, 16, ~uint64_t{0}); },
       "exceed the file's"},
      {"absurd data size", [&](Bytes& b) { set_u64(b, 32, uint64_t{1} << 62); },
       "exceed the file's"},
      {"data offset", [&](Bytes& b) { set_u64(b, 24, get_u64(b, 24) + 64); }, "data offset"},
      {"absurd tensor count", [&](Bytes& b) { set_u32(b, 44, 0xFFFFFFFFu); }, "the limit is"},
      {"one tensor too many", [&](Bytes& b) { set_u32(b, 44, 3); }, "directory ends inside"},
      {"one tensor too few", [&](Bytes& b) { set_u32(b, 44, 1); }, "unused bytes"},
      {"flags", [&](Bytes& b) { set_u32(b, 12, 1); }, "unsupported flags"},
      {"reserved", [&](Bytes& b) { b[50] = 1; }, "reserved header byte 50"},
      {"key with a NUL", [&](Bytes& b) { std::memcpy(&b[find_text(b, "width")], "arch\0", 5); },
       "invalid key"},
  };
  for (const Case& c : cases) {
    Bytes b = good;
    c.damage(b);
    refresh_checksums(b);
    const std::string e = load_error(b);
    EXPECT_NE(e.find(c.message), std::string::npos) << c.what << ": got \"" << e << "\"";
  }
}

TEST_F(TensorFileTest, DuplicateMetadataKeyIsRejected) {
  TensorFile f;
  f.metadata = {{"k1", "a"}, {"k2", "b"}};
  const std::string p = (dir_ / "m.cnt").string();
  save_tensor_file(p, f);
  Bytes b = read_bytes(p);
  b[find_text(b, "k2")] = 'k';
  b[find_text(b, "k2") + 1] = '1';
  refresh_checksums(b);
  EXPECT_NE(load_error(b).find("duplicate metadata key 'k1'"), std::string::npos) << load_error(b);
}

// Random damage behind valid checksums: every file either loads or throws FormatError.
TEST_F(TensorFileTest, RandomDamageNeverCrashes) {
  const Bytes good = read_bytes(save_sample());
  const uint64_t d = get_u64(good, 16);
  std::mt19937 rng(2024);
  const int rounds = cullnet::test::sanitized() ? 300 : 2000;
  int loaded = 0;
  for (int round = 0; round < rounds; ++round) {
    Bytes b = good;
    const int edits = 1 + static_cast<int>(rng() % 4);
    for (int k = 0; k < edits; ++k) {
      const size_t i = 8 + rng() % (64 + d - 8);  // anywhere in the header and directory
      b[i] = static_cast<uint8_t>(rng() % 4 == 0 ? 0xFF : rng());
    }
    refresh_checksums(b);
    if (load_error(b).empty()) ++loaded;
  }
  EXPECT_LT(loaded, rounds);
}

TEST_F(TensorFileTest, LoadWeightsChecksNamesAndShapes) {
  Tensor w = iota_tensor({4, 3}, 0.f), b = iota_tensor({4}, 1.f), mean = iota_tensor({4}, 2.f);
  Parameter pw, pb;
  std::vector<NamedTensor> model = {
      {"fc.weight", &w, &pw}, {"fc.bias", &b, &pb}, {"bn.running_mean", &mean, nullptr}};
  const std::string p = (dir_ / "w.cnt").string();
  save_weights(p, {{"arch", "tiny"}}, model);

  Tensor w2({4, 3}), b2({4}), mean2({4});
  std::vector<NamedTensor> other = {
      {"fc.weight", &w2, nullptr}, {"fc.bias", &b2, nullptr}, {"bn.running_mean", &mean2, nullptr}};
  EXPECT_EQ(load_weights(p, other).at("arch"), "tiny");
  EXPECT_EQ(std::memcmp(w2.data(), w.data(), 12 * sizeof(float)), 0);
  EXPECT_EQ(mean2[3], mean[3]);

  const auto error = [&](const std::vector<NamedTensor>& ts) -> std::string {
    try {
      load_weights(p, ts);
    } catch (const FormatError& e) {
      return e.what();
    }
    return "";
  };
  Tensor extra({2}), wrong({3, 4});
  auto missing = other;
  missing.push_back({"fc2.weight", &extra, nullptr});
  EXPECT_NE(error(missing).find(p + ": missing tensor 'fc2.weight' of shape (2)"),
            std::string::npos);
  auto unexpected = other;
  unexpected.erase(unexpected.begin() + 1);
  EXPECT_NE(error(unexpected).find(p + ": unexpected tensor 'fc.bias' of shape (4)"),
            std::string::npos);
  auto wrong_shape = other;
  wrong_shape[0].value = &wrong;
  w2.zero();
  const std::string e = error(wrong_shape);
  EXPECT_NE(e.find(p + ": tensor 'fc.weight': expected shape (3, 4), found (4, 3)"),
            std::string::npos)
      << e;
  EXPECT_EQ(b2[0], b[0]);
  // All or nothing: the failed loads above wrote nothing.
  EXPECT_EQ(wrong[0], 0.f);
  EXPECT_EQ(w2[5], 0.f);
}

TEST_F(TensorFileTest, WeightLoadersSkipOptimiserState) {
  Tensor w = iota_tensor({3}, 0.f);
  TensorFile f;
  add_weights(f, {{"w", &w, nullptr}});
  f.tensors.emplace_back(std::string(kOptimiserStatePrefix) + "sgd/momentum/w", Tensor({3}));
  const std::string p = (dir_ / "ckpt.cnt").string();
  save_tensor_file(p, f);
  Tensor w2({3});
  load_weights(p, {{"w", &w2, nullptr}});
  EXPECT_EQ(w2[2], w[2]);
}

TEST_F(TensorFileTest, SaveIntoMissingFolderLeavesNothing) {
  const fs::path p = dir_ / "no-such-folder" / "w.cnt";
  EXPECT_THROW(save_tensor_file(p.string(), sample()), std::system_error);
  EXPECT_FALSE(fs::exists(dir_ / "no-such-folder"));
  EXPECT_TRUE(folder_entries().empty());
}

TEST_F(TensorFileTest, FailedSaveLeavesThePreviousFileUntouched) {
  const std::string p = save_sample("w.cnt");
  const Bytes before = read_bytes(p);

  // Invalid content is refused before anything is written.
  TensorFile bad = sample();
  bad.tensors.emplace_back("has space", Tensor({1}));
  EXPECT_THROW(save_tensor_file(p, bad), std::invalid_argument);
  bad.tensors.back() = {"rank0", Tensor()};
  EXPECT_THROW(save_tensor_file(p, bad), std::invalid_argument);

  // A write that fails half-way (the file-size limit makes write() return EFBIG).
  TensorFile big;
  big.tensors.emplace_back("big", Tensor({1 << 18}));  // 1 MiB
  rlimit saved{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &saved), 0);
  auto* old_handler = ::signal(SIGXFSZ, SIG_IGN);
  rlimit small = saved;
  small.rlim_cur = 64 * 1024;
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &small), 0);
  bool threw = false;
  try {
    save_tensor_file(p, big);
  } catch (const std::system_error& e) {
    threw = true;
    EXPECT_NE(std::string(e.what()).find(".tmp-"), std::string::npos) << e.what();
  }
  ::setrlimit(RLIMIT_FSIZE, &saved);
  ::signal(SIGXFSZ, old_handler);
  EXPECT_TRUE(threw);

  // The rename fails when the final name is a folder.
  fs::create_directory(dir_ / "a-folder");
  EXPECT_THROW(save_tensor_file((dir_ / "a-folder").string(), sample()), std::system_error);

  EXPECT_EQ(read_bytes(p), before);
  EXPECT_EQ(folder_entries(), (std::vector<std::string>{"a-folder", "w.cnt"}));
  expect_same(load_tensor_file(p), sample());
}

TEST_F(TensorFileTest, SaveReplacesAnExistingFile) {
  const std::string p = save_sample("w.cnt");
  TensorFile f;
  f.metadata["arch"] = "second";
  save_tensor_file(p, f);
  EXPECT_EQ(load_tensor_file(p).metadata.at("arch"), "second");
  EXPECT_EQ(folder_entries(), std::vector<std::string>{"w.cnt"});
}

TEST_F(TensorFileTest, NameRules) {
  EXPECT_TRUE(is_valid_tensor_name("backbone.layers.0.conv.weight"));
  EXPECT_TRUE(is_valid_tensor_name("optim/sgd/momentum/a:b-c_d"));
  EXPECT_TRUE(is_valid_tensor_name(std::string(255, 'x')));
  EXPECT_FALSE(is_valid_tensor_name(std::string(256, 'x')));
  EXPECT_FALSE(is_valid_tensor_name(""));
  EXPECT_FALSE(is_valid_tensor_name("a b"));
  EXPECT_FALSE(is_valid_tensor_name("caf\xc3\xa9"));
  EXPECT_FALSE(is_valid_tensor_name(std::string("a\0b", 3)));
}

}  // namespace
}  // namespace cullnet::nn
