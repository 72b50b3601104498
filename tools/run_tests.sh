#!/usr/bin/env bash
# Lints the workspace (ruff, rules in pyproject.toml), then runs the whole pytest suite in the
# bootstrapped workspace. A lint finding fails the run before any test starts. pytest's "no tests
# collected" (exit 5) is a failure here: a suite that ran nothing proves nothing.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
. tools/env.sh
echo "run_tests: ruff check"
if ! ruff check --no-cache .; then
  echo "run_tests: lint failed (ruff check above); fix the findings or see pyproject.toml" >&2
  exit 1
fi
python -m pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "run_tests: pytest collected no tests; treating as failure" >&2
  exit 1
fi
exit "$rc"
