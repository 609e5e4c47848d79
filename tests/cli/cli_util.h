// Running the built `cullnet` program from tests: its path comes from CMake
// (CULLNET_PROGRAM = $<TARGET_FILE:cullnet>); each run's stdout and stderr go to files in
// a scratch folder, so a test reads them whole after the program exits (no pipes to
// drain). Children get OMP_NUM_THREADS=1: results are deterministic per thread count, and
// ctest runs suites side by side.
#pragma once

#include <fcntl.h>
#include <signal.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#ifndef CULLNET_PROGRAM
#error "CULLNET_PROGRAM (the path of the built cullnet program) must be defined by CMake"
#endif

extern char** environ;

namespace cullnet::test {

inline std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

inline void write_text(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << text;
  if (!out) throw std::runtime_error("cannot write " + path);
}

// A fresh, empty folder under the system's temporary directory.
inline std::string cli_scratch_dir(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("cullnet_cli_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

// A started `cullnet` process.
class Child {
 public:
  // Starts CULLNET_PROGRAM with `args`, stdout to `out_path`, stderr to `err_path`, and
  // `env` ("NAME=value") added to this process's environment.
  Child(const std::vector<std::string>& args, const std::string& out_path,
        const std::string& err_path, const std::vector<std::string>& env = {})
      : out_path_(out_path), err_path_(err_path) {
    // Everything the child needs is built before fork(): after it, only exec.
    std::vector<std::string> argv_s = {CULLNET_PROGRAM};
    argv_s.insert(argv_s.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (auto& a : argv_s) argv.push_back(a.data());
    argv.push_back(nullptr);
    std::vector<std::string> env_s;
    for (char** e = environ; *e != nullptr; ++e)
      if (std::strncmp(*e, "OMP_NUM_THREADS=", 16) != 0) env_s.emplace_back(*e);
    env_s.emplace_back("OMP_NUM_THREADS=1");
    env_s.insert(env_s.end(), env.begin(), env.end());
    std::vector<char*> envp;
    for (auto& e : env_s) envp.push_back(e.data());
    envp.push_back(nullptr);
    const int out = ::open(out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    const int err = ::open(err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (out < 0 || err < 0)
      throw std::runtime_error("cannot create " + out_path + " / " + err_path);
    pid_ = ::fork();
    if (pid_ == 0) {
      ::dup2(out, 1);
      ::dup2(err, 2);
      ::execve(argv[0], argv.data(), envp.data());
      ::_exit(127);
    }
    ::close(out);
    ::close(err);
    if (pid_ < 0) throw std::runtime_error("fork failed");
  }
  Child(const Child&) = delete;
  Child& operator=(const Child&) = delete;
  ~Child() {
    if (pid_ > 0 && !reaped_) {
      ::kill(pid_, SIGKILL);
      wait();
    }
  }

  pid_t pid() const { return pid_; }
  // True while it runs (reaps it when it has ended).
  bool running() {
    if (reaped_) return false;
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) == pid_) {
      status_ = status;
      reaped_ = true;
    }
    return !reaped_;
  }
  void kill(int sig) { ::kill(pid_, sig); }
  // SIGSTOP, and waits until it is stopped; false when it ended instead (then reaped).
  bool stop() {
    if (reaped_) return false;
    ::kill(pid_, SIGSTOP);
    for (;;) {
      int status = 0;
      const pid_t r = ::waitpid(pid_, &status, WUNTRACED);
      if (r < 0 && errno == EINTR) continue;
      if (r == pid_ && WIFSTOPPED(status)) return true;
      status_ = status;
      reaped_ = true;
      return false;
    }
  }
  void resume() { ::kill(pid_, SIGCONT); }
  // Waits for the end; the raw waitpid status.
  int wait() {
    if (!reaped_) {
      while (::waitpid(pid_, &status_, 0) < 0 && errno == EINTR) {
      }
      reaped_ = true;
    }
    return status_;
  }
  std::string out() const { return read_text(out_path_); }
  std::string err() const { return read_text(err_path_); }

 private:
  std::string out_path_, err_path_;
  pid_t pid_ = -1;
  int status_ = 0;
  bool reaped_ = false;
};

struct Outcome {
  int exit_code = -1;  // -1: ended by a signal
  int signal = 0;
  std::string out, err;
};

// Runs `cullnet args...` to the end, with `env` added to the environment; its output files
// are `<dir>/<tag>.out|.err`.
inline Outcome run_cullnet(const std::vector<std::string>& args, const std::string& dir,
                           const std::string& tag, const std::vector<std::string>& env = {}) {
  Child c(args, dir + "/" + tag + ".out", dir + "/" + tag + ".err", env);
  const int status = c.wait();
  Outcome o;
  if (WIFEXITED(status)) o.exit_code = WEXITSTATUS(status);
  if (WIFSIGNALED(status)) o.signal = WTERMSIG(status);
  o.out = c.out();
  o.err = c.err();
  return o;
}

// "cullnet a b c" with its output, for failure messages.
inline std::string describe(const std::vector<std::string>& args, const Outcome& o) {
  std::string s = "cullnet";
  for (const auto& a : args) s += " " + a;
  return s + "\n  exit " + std::to_string(o.exit_code) + "\n  stdout: " + o.out.substr(0, 2000) +
         "\n  stderr: " + o.err.substr(0, 2000);
}

// A 6 cm cube (OBJ, metres) for `cullnet synth`.
inline std::string write_cube_obj(const std::string& dir) {
  const std::string path = dir + "/cube.obj";
  write_text(path,
             "v -0.03 -0.03 -0.03\nv 0.03 -0.03 -0.03\nv 0.03 0.03 -0.03\nv -0.03 0.03 -0.03\n"
             "v -0.03 -0.03 0.03\nv 0.03 -0.03 0.03\nv 0.03 0.03 0.03\nv -0.03 0.03 0.03\n"
             "f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\n"
             "f 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n");
  return path;
}

// `cullnet synth` of `count` images of the cube at 64x64 into `<dir>/data` (train only);
// throws with the program's output when it fails.
inline std::string synth_cube_dataset(const std::string& dir, int count, int seed = 4) {
  const std::vector<std::string> full = {
      "synth",       "--mesh",  write_cube_obj(dir),   "--mesh-scale", "1",     "--out",
      dir + "/data", "--count", std::to_string(count), "--size",       "64x64", "--split-test",
      "0",           "--seed",  std::to_string(seed),  "--quiet"};
  const Outcome o = run_cullnet(full, dir, "synth");
  if (o.exit_code != 0) throw std::runtime_error("synth failed: " + describe(full, o));
  return dir + "/data";
}

}  // namespace cullnet::test
