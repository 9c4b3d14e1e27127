#!/usr/bin/env bash
# Runs benchmarks/bench_thinning.py against OpenCV contrib's Zhang-Suen in a separate venv.
#
# opencv-contrib-python-headless (which has cv2.ximgproc) and the project's
# opencv-python-headless both install the top-level module cv2 and clash, so the baseline
# lives in its own venv, .venv-bench (to be gitignored; built on the first run, rebuilt when
# the versions below change). Never install contrib into .venv.
# Versions of numpy, numba and scikit-image are taken from requirements.txt, so they stay
# set in one place; opencv-contrib gets the same range as opencv-python-headless there.
# Extra arguments are passed to the benchmark (e.g. --repeats 50).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${MVEE_BENCH_VENV:-$root/.venv-bench}"
python="${PYTHON:-python3}"
req="$root/requirements.txt"

spec() {  # the requirement spec of package $1 from requirements.txt, comment stripped
  local line
  line="$(grep -E "^$1([<>=!~ ]|$)" "$req" | sed 's/#.*//; s/[[:space:]]*$//')" \
    || { echo "[bench] $1 is not in $req" >&2; exit 1; }
  echo "$line"
}
cv_spec="$(spec opencv-python-headless)"
numpy_spec="$(spec numpy)"
numba_spec="$(spec numba)"
skimage_spec="$(spec scikit-image)"
wanted=("opencv-contrib-python-headless${cv_spec#opencv-python-headless}" "$numpy_spec"
        "$numba_spec" "$skimage_spec")

stamp="$venv/.bench-requirements"
want="$(printf '%s\n' "${wanted[@]}")"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "[bench] building $venv with: ${wanted[*]}" >&2
  "$python" -m venv "$venv" >&2
  "$venv/bin/python" -m pip install --quiet --upgrade pip >&2
  "$venv/bin/python" -m pip install --quiet "${wanted[@]}" >&2
  if "$venv/bin/python" -m pip show opencv-python-headless >/dev/null 2>&1; then
    echo "[bench] opencv-python-headless got pulled into $venv; it clashes with contrib" >&2
    exit 1
  fi
  printf '%s\n' "${wanted[@]}" > "$stamp"
fi
"$venv/bin/python" -c 'import cv2; cv2.ximgproc.thinning' \
  || { echo "[bench] cv2.ximgproc missing in $venv" >&2; exit 1; }

# The project itself is not installed into the bench venv: it is imported from the source tree.
export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
exec "$venv/bin/python" "$root/benchmarks/bench_thinning.py" "$@"
