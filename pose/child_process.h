// Running a parser of untrusted input in a child process (docs/robustness.md, "Open"):
// assimp 5.2 is not instrumented and has aborted, hung and corrupted its heap on bad
// files. In a forked child, whatever it does there costs only the child: the parent gets
// the bytes the work returned, or a std::runtime_error that says what happened to it.
//
// The child is made with fork() and runs only `work` on the calling thread (the parent's
// OpenMP threads do not exist there, and `work` must not start any), then leaves with
// _exit, so no destructor or atexit handler of the parent runs twice. POSIX only.
#pragma once

#include <functional>
#include <string>

namespace cullnet::pose {

struct ChildOptions {
  double timeout_seconds = 300;               // the child is killed after this long
  size_t max_output_bytes = size_t{1} << 34;  // more output than this is refused (16 GiB)
};

// Runs `work` in a child and returns its result. Throws std::runtime_error starting with
// `what` when:
//   - `work` throws (the message of its exception, passed back),
//   - the child dies by a signal (e.g. an abort or a segfault in the parser: named),
//   - it exits without a result, or does not finish within the timeout (then killed),
//   - its output exceeds max_output_bytes;
// and when fork or pipe fail.
std::string run_in_child(const std::function<std::string()>& work, const std::string& what,
                         const ChildOptions& options = {});

}  // namespace cullnet::pose
