#!/usr/bin/env bash
# Create (or update) the project's virtual environment in .venv.
# Idempotent: a second run with nothing to change takes a few seconds.
#
#   bash scripts/setup_env.sh          # .venv from requirements.txt (development: the add-on's
#                                      # requirements-runtime.txt, plus bpy, previews, tests)
#   bash scripts/setup_env.sh --clip   # also .venv-clip from requirements-clip.txt: the optional
#                                      # CLIP text encoder (open_clip needs torchvision, which does
#                                      # not load beside the main venv's CPU torch)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}

make_venv() {  # make_venv DIR REQUIREMENTS CHECK_IMPORTS
  local dir=$1 req=$2 check=$3
  if [ ! -x "$dir/bin/python" ]; then
    "$PY" -m venv "$dir"
  fi
  local stamp=$dir/.requirements.sha want
  # The stamp covers the file and the files it includes (`-r requirements-runtime.txt`).
  want=$(cat "$req" $(sed -n 's/^-r[[:space:]]*//p' "$req") | sha256sum | cut -d' ' -f1)
  if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    "$dir/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" 2>&1 \
      | grep -v "is ignored: it is neither a file nor a directory" || true
    "$dir/bin/python" -c "import $check"
    echo "$want" > "$stamp"
  fi
}

make_venv .venv requirements.txt "bpy, torch, roma, numpy, scipy"
if [ "${1:-}" = "--clip" ]; then
  make_venv .venv-clip requirements-clip.txt "torch, torchvision, open_clip, numpy, scipy"
fi
