# Sourced by demo.sh and test.sh: make ./.venv and install fxh into it (once; fast after).
# Usage: source scripts/env.sh demo|test
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
EXTRAS="$1"
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
PY=.venv/bin/python
pip_quiet() {  # pip, without the notes about this machine's local package folders
  "$PY" -m pip install -q --disable-pip-version-check "$@" 2>&1 | sed '/^WARNING: Location/d'
}
STAMP=".venv/.fxh-installed-$EXTRAS"
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  pip_quiet --upgrade pip
  # The CPU build of torch 2.13.0: the extras only ask torch>=2.1, and naming the version keeps
  # pip from pulling a multi-GB CUDA build.
  pip_quiet torch==2.13.0
  if [ "$EXTRAS" = "test" ]; then
    pip_quiet -e ".[test,torch,model,eval]"
  else
    pip_quiet -e ".[model]"
  fi
  "$PY" -c "import fxh_data, fxh_cli, fxh_schemas"  # fail here, not later, if the install did not work
  touch "$STAMP"
fi
export PATH="$ROOT/.venv/bin:$PATH"
