#!/usr/bin/env bash
# The test suite, in ./.venv (made and filled on first use): lint (ruff) first, then pytest.
# Extra arguments go to pytest.
source "$(dirname "$0")/env.sh" test
export HF_HUB_OFFLINE=1
if ! .venv/bin/ruff check .; then
  echo "lint failed: ruff check . found the problems above (.venv/bin/ruff check . --fix fixes some)" >&2
  exit 1
fi
set +e
python -m pytest -n 2 -q "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "no tests were collected: failing" >&2
  exit 1
fi
exit "$rc"
