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
echo "setup: .venv ready ($(.venv/bin/python --version))"
