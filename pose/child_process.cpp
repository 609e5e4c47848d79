#include "pose/child_process.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <stdexcept>

namespace cullnet::pose {

namespace {

// The child's reply on the pipe: one status byte, then the result or the error message.
constexpr char kResult = 'R';
constexpr char kError = 'E';

// Writes all of `n` bytes; false when the pipe is gone.
bool write_all(int fd, const char* p, size_t n) {
  while (n > 0) {
    const ssize_t w = ::write(fd, p, n);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return false;
    p += w;
    n -= static_cast<size_t>(w);
  }
  return true;
}

[[noreturn]] void child_main(const std::function<std::string()>& work, int fd) {
  char status = kResult;
  std::string reply;
  try {
    reply = work();
  } catch (const std::exception& e) {
    status = kError;
    reply = e.what();
  } catch (...) {
    status = kError;
    reply = "an exception that is not a std::exception";
  }
  const bool ok = write_all(fd, &status, 1) && write_all(fd, reply.data(), reply.size());
  ::close(fd);
  ::_exit(ok ? 0 : 3);
}

std::string signal_name(int sig) {
  const char* d = ::strsignal(sig);
  return "signal " + std::to_string(sig) + (d ? std::string(" (") + d + ")" : std::string());
}

}  // namespace

std::string run_in_child(const std::function<std::string()>& work, const std::string& what,
                         const ChildOptions& options) {
  int fds[2];
  if (::pipe2(fds, O_CLOEXEC) != 0)
    throw std::runtime_error(what + ": cannot make a pipe: " + std::strerror(errno));
  const pid_t pid = ::fork();
  if (pid < 0) {
    const int e = errno;
    ::close(fds[0]);
    ::close(fds[1]);
    throw std::runtime_error(what + ": cannot start a child process: " + std::strerror(e));
  }
  if (pid == 0) {
    ::close(fds[0]);
    child_main(work, fds[1]);
  }
  ::close(fds[1]);

  using Clock = std::chrono::steady_clock;
  const auto deadline =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(std::max(0.0, options.timeout_seconds)));
  std::string out;
  std::string failure;  // set when the parent gives up on the child
  char buffer[1 << 16];
  for (;;) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() <= 0) {
      failure =
          "did not finish within " + std::to_string(options.timeout_seconds) + " s and was stopped";
      break;
    }
    pollfd p{fds[0], POLLIN, 0};
    const int r = ::poll(&p, 1, static_cast<int>(std::min<int64_t>(left.count(), 1000)));
    if (r < 0 && errno == EINTR) continue;
    if (r < 0) {
      failure = std::string("cannot wait for the child: ") + std::strerror(errno);
      break;
    }
    if (r == 0) continue;
    const ssize_t n = ::read(fds[0], buffer, sizeof buffer);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      failure = std::string("cannot read the child's result: ") + std::strerror(errno);
      break;
    }
    if (n == 0) break;  // the child closed its end: done or dead
    if (out.size() + static_cast<size_t>(n) > options.max_output_bytes + 1) {
      failure = "returned more than " + std::to_string(options.max_output_bytes) + " bytes";
      break;
    }
    out.append(buffer, static_cast<size_t>(n));
  }
  ::close(fds[0]);
  if (!failure.empty()) ::kill(pid, SIGKILL);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (!failure.empty()) throw std::runtime_error(what + ": the parser " + failure);
  if (WIFSIGNALED(status))
    throw std::runtime_error(what + ": the parser crashed with " + signal_name(WTERMSIG(status)));
  if (out.empty() || !WIFEXITED(status) || WEXITSTATUS(status) != 0)
    throw std::runtime_error(what + ": the parser ended without a result (exit status " +
                             std::to_string(WIFEXITED(status) ? WEXITSTATUS(status) : -1) + ")");
  if (out[0] == kError) throw std::runtime_error(out.substr(1));
  if (out[0] != kResult)
    throw std::runtime_error(what + ": the parser returned a malformed result");
  return out.substr(1);
}

}  // namespace cullnet::pose
