#!/bin/sh
# Usage: expect_failure.sh MESSAGE COMMAND [ARGS...]
# Runs COMMAND, shows its output, and succeeds only when it exits non-zero and its output
# contains MESSAGE (a fixed string; empty: any failure will do).
message=$1
shift
out=$("$@" 2>&1)
rc=$?
printf '%s\n' "$out"
echo "expect_failure.sh: exit status $rc"
[ "$rc" -ne 0 ] || { echo "expect_failure.sh: expected a failure"; exit 1; }
[ -z "$message" ] || printf '%s' "$out" | grep -qF -- "$message" ||
  { echo "expect_failure.sh: expected the message: $message"; exit 1; }
