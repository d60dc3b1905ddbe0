#!/usr/bin/env bash
# Set up robotherd on a fresh machine: system GL libraries for off-screen MuJoCo rendering, then .venv/.
# Idempotent: each part is skipped when already in place (the Makefile also skips the whole script when
# pyproject.toml has not changed since the last successful run).
set -euo pipefail
cd "$(dirname "$0")/.."

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }

missing=()
have_lib 'libEGL.so.1' || missing+=(libegl1)
have_lib 'libEGL_mesa.so.0' || missing+=(libegl-mesa0 libgl1-mesa-dri)
have_lib 'libOSMesa.so' || missing+=(libosmesa6)
have_lib 'libGL.so.1' || missing+=(libgl1)
if ((${#missing[@]})); then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    echo "setup: installing system libraries for off-screen rendering: ${missing[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "setup: warning: missing ${missing[*]} (install them for video rendering: apt-get install ${missing[*]})" >&2
  fi
fi

python=${PYTHON:-python3}
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "setup: $python is $("$python" --version 2>&1); robotherd needs Python >= 3.11 (set PYTHON=...)" >&2
  exit 2
fi
[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]'

# Compile the numba kernels now (numba caches them beside the sources), so that the first command after set-up is
# warm: one tiny run of each command the README shows. A run's output is shown only if it fails (exit status 1 is
# the experiment's "target not reached", expected after one iteration).
warm=$(mktemp -d)
trap 'rm -rf "$warm"' EXIT
warm_up() {
  local status=0
  .venv/bin/python -m "$@" >"$warm/log" 2>&1 || status=$?
  if [ "$status" -gt 1 ]; then
    cat "$warm/log" >&2
    echo "setup: the warm-up run 'python -m $*' failed (exit status $status)" >&2
    exit 1
  fi
}
echo "setup: compiling the numba kernels (once; a minute or two) ..."
warm_up robotherd.train --algo sarsa --agents 100 --D 20 --episodes 20 --out "$warm/paper.npz" --quiet
warm_up robotherd.train --algo sarsa --model meanfield --agents 100 --D 20 --episodes 20 --out "$warm/meanfield.npz" \
  --quiet  # the mean field has a kernel of its own (learning.tabular.kernels._meanfield_chunk)
warm_up robotherd.train --algo qlearning --recipe robotherd --agents 10 --beta 0.1 --D 10 --exact --episodes 20 \
  --out "$warm/recipe.npz" --quiet
warm_up robotherd.train --algo qlearning --recipe robotherd --agents 10 --beta 0.1 --D 10 --exact --target any \
  --episodes 20 --out "$warm/any.npz" --quiet
warm_up robotherd.evaluate --policy sarsa --runs 10
warm_up robotherd.evaluate --policy "$warm/recipe.npz" --method exact --optimum
warm_up robotherd.optimal --agents 10 --beta 0.1 --exact --quiet
warm_up robotherd.experiment --policy sarsa --no-video --max-iterations 1
echo "setup: .venv ready ($(.venv/bin/python --version))"
