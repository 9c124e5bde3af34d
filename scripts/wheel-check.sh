#!/usr/bin/env bash
# A plain wheel install runs the main job: build the wheel, install it into a
# fresh virtual environment outside the checkout, and run `datagen scene` and
# a one-scene `datagen build` from an empty folder there.
set -euo pipefail
python=${PYTHON:-python3.11}
checkout=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
quiet() { "$@" 2>&1 | { grep -v "^WARNING: Location" || true; }; return "${PIPESTATUS[0]}"; }
# Built from a copy of the tracked tree, so setuptools' build/ stays out of the checkout.
mkdir "$work/src"
git -C "$checkout" ls-files -z --cached --others --exclude-standard | (cd "$checkout" && xargs -0 tar -cf - 2>/dev/null) | tar -xf - -C "$work/src"
quiet "$python" -m pip wheel -q --no-deps -w "$work/dist" "$work/src"
"$python" -m venv "$work/venv"
quiet "$work/venv/bin/python" -m pip install -q "$work/dist"/bokeh_datagen-*.whl
cd "$work"
installed=$("$work/venv/bin/python" -c 'import datagen; print(datagen.__file__)')
case "$installed" in
  "$work"/venv/*) ;;
  *) echo "wheel check: datagen was imported from $installed, not the fresh venv" >&2; exit 1 ;;
esac
"$work/venv/bin/datagen" scene --seed 1 --index 0 --size 64 --out "$work/scene"
"$work/venv/bin/datagen" build --scenes 1 --size 64 --set variants=1 --out "$work/dataset"
"$work/venv/bin/datagen" verify "$work/dataset"
echo "wheel check: a fresh venv outside the checkout ran datagen scene, build and verify"
