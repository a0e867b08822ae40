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
# Headless rendering (fxh-data preview) needs Mesa's EGL from the system; install it if missing.
if ! ldconfig -p | grep -q 'libEGL_mesa.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing Mesa EGL (libegl1 libegl-mesa0 libgl1-mesa-dri) for headless rendering" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null
  else
    echo "note: Mesa's libEGL was not found; fxh-data preview needs it (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)" >&2
  fi
fi
# Blender, which tests/test_blender.py runs headless on the exports (its glTF importer needs numpy in
# Blender's Python: python3-numpy); installed where apt-get can (about 400 MB), else the tests say why
# they are skipped. FXH_NO_BLENDER=1 leaves it out.
if [ "$EXTRAS" = "test" ] && [ -z "${FXH_NO_BLENDER:-}" ] && ! command -v blender >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing Blender (blender python3-numpy) for tests/test_blender.py; FXH_NO_BLENDER=1 skips it" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends blender \
      python3-numpy >/dev/null || echo "note: apt-get could not install blender; tests/test_blender.py will be skipped" >&2
  else
    echo "note: blender not found; tests/test_blender.py will be skipped (apt-get install blender python3-numpy)" >&2
  fi
fi
STAMP=".venv/.fxh-installed-$EXTRAS"
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  pip_quiet --upgrade pip
  # The CPU build of torch 2.13.0: the extras only ask torch>=2.4, and naming the version keeps
  # pip from pulling a multi-GB CUDA build.
  pip_quiet torch==2.13.0
  if [ "$EXTRAS" = "test" ]; then
    pip_quiet -e ".[test,torch,model,eval,preview]"
  else
    pip_quiet -e ".[model,eval,preview,usd]"
  fi
  "$PY" -c "import fxh_data, fxh_cli, fxh_schemas"  # fail here, not later, if the install did not work
  touch "$STAMP"
fi
# The Khronos glTF validator (npm), which tests/test_export.py runs on the glb fxh writes: into
# .venv/node, pinned; without node/npm the test says it is skipped and why.
GLTF_VALIDATOR="gltf-validator@2.0.0-dev.3.10"
if [ "$EXTRAS" = "test" ] && [ ! -f ".venv/node/node_modules/gltf-validator/package.json" ]; then
  if command -v npm >/dev/null && command -v node >/dev/null; then
    npm install --prefix .venv/node --no-audit --no-fund --silent "$GLTF_VALIDATOR" >&2 \
      || echo "note: npm could not install $GLTF_VALIDATOR; the glTF validator test will be skipped" >&2
  else
    echo "note: node/npm not found; the glTF validator test will be skipped (apt-get install nodejs npm)" >&2
  fi
fi
export PATH="$ROOT/.venv/bin:$PATH"
