// remove_stale_temporaries (nn/io/tensor_file.h): the clean-up half of save_tensor_file's
// "<path>.tmp-<pid>" protocol, for a run that starts after one killed while saving.
#include <signal.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <filesystem>
#include <system_error>

#include "nn/io/tensor_file.h"

namespace cullnet::nn {

namespace {

// The pid of "<base>.tmp-<pid>", or 0 when `name` is not such a name.
pid_t temporary_pid(const std::string& name, const std::string& base) {
  const std::string prefix = base + ".tmp-";
  if (name.size() <= prefix.size() || name.compare(0, prefix.size(), prefix) != 0) return 0;
  const std::string digits = name.substr(prefix.size());
  if (digits.size() > 10) return 0;
  long long pid = 0;
  for (char c : digits) {
    if (c < '0' || c > '9') return 0;
    pid = pid * 10 + (c - '0');
  }
  return pid > 0 && pid <= INT_MAX ? static_cast<pid_t>(pid) : 0;
}

// EPERM: the process exists but belongs to another user.
bool running(pid_t pid) {
  return ::kill(pid, 0) == 0 || errno == EPERM;
}

}  // namespace

std::vector<std::string> remove_stale_temporaries(const std::string& path) {
  namespace fs = std::filesystem;
  const fs::path target(path);
  const fs::path folder = target.has_parent_path() ? target.parent_path() : fs::path(".");
  const std::string base = target.filename().string();
  std::vector<std::string> removed;
  std::error_code ec;
  fs::directory_iterator it(folder, ec);
  if (ec) return removed;  // no folder yet: nothing was left in it
  for (const fs::directory_entry& e : it) {
    const pid_t pid = temporary_pid(e.path().filename().string(), base);
    if (pid == 0 || (pid != ::getpid() && running(pid))) continue;
    if (fs::remove(e.path(), ec))
      removed.push_back(e.path().string() + " (left by process " + std::to_string(pid) +
                        ", not running)");
  }
  return removed;
}

}  // namespace cullnet::nn
