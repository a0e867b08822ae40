#!/usr/bin/env bash
# The test suite, in ./.venv (made and filled on first use). Extra arguments go to pytest.
source "$(dirname "$0")/env.sh" test
export HF_HUB_OFFLINE=1
set +e
python -m pytest -n 2 -q "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "no tests were collected: failing" >&2
  exit 1
fi
exit "$rc"
