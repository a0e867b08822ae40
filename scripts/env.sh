# Sourced by demo.sh and test.sh: make ./.venv and install fxh into it (once; fast after).
# Usage: source scripts/env.sh [EXTRAS]    e.g. "test"
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
PY=.venv/bin/python
EXTRAS="${1:-}"
STAMP=".venv/.fxh-installed-${EXTRAS:-core}"
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  "$PY" -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
  if [ "$EXTRAS" = "test" ]; then
    # The CPU build of torch 2.13.0 (the torch extra only needs torch>=2.1; naming the version keeps pip
    # from pulling a multi-GB CUDA build).
    "$PY" -m pip install -q --disable-pip-version-check torch==2.13.0 2>&1 | grep -v "^WARNING: Location" || true
  fi
  "$PY" -m pip install -q --disable-pip-version-check -e ".${EXTRAS:+[$EXTRAS]}" 2>&1 | grep -v "^WARNING: Location" || true
  "$PY" -c "import fxh_data, fxh_cli, fxh_schemas" # fail here, not later, if the install did not work
  touch "$STAMP"
fi
export PATH="$ROOT/.venv/bin:$PATH"
