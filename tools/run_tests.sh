#!/usr/bin/env bash
# Runs the whole pytest suite in the bootstrapped workspace. pytest's "no tests
# collected" (exit 5) is a failure here: a suite that ran nothing proves nothing.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
. tools/env.sh
python -m pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "run_tests: pytest collected no tests; treating as failure" >&2
  exit 1
fi
exit "$rc"
