# Sourced by scripts/sim and scripts/test: create or reuse .venv, install the project into it
# (again only when its build inputs changed), and install the Debian packages the run needs
# when they are missing.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-python3}"

# Debian packages the runs need (binary name -> package).
declare -A DEB_FOR=( [espeak-ng]=espeak-ng [sox]=sox [ffmpeg]=ffmpeg [aplay]=alsa-utils [arecord]=alsa-utils )
need_deb() {
  local missing=()
  for bin in "$@"; do
    command -v "$bin" >/dev/null 2>&1 || missing+=("${DEB_FOR[$bin]}")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "installing Debian packages: ${missing[*]}" >&2
    local sudo=""
    [ "$(id -u)" -ne 0 ] && sudo="sudo"
    if ! { $sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}"; } >&2; then
      echo "warning: could not install ${missing[*]}; tests that need them will say so" >&2
    fi
  fi
}

if [ ! -x .venv/bin/python ]; then
  echo "creating .venv" >&2
  "$PY" -m venv .venv
fi
VPY="$ROOT/.venv/bin/python"
# what the install depends on: the project files and the C sources of the flow kernel
stamp_inputs() {
  local files=(pyproject.toml setup.py)
  shopt -s nullglob
  files+=(robotapp/flow/*.c robotapp/flow/*.h)
  shopt -u nullglob
  cat "${files[@]}" | sha256sum | cut -c1-16
}
STAMP=".venv/.robotapp-installed-$(stamp_inputs)"
if [ ! -f "$STAMP" ]; then
  echo "installing robotapp into .venv" >&2
  "$VPY" -m pip install -q --disable-pip-version-check -e '.[test]' >&2
  rm -f .venv/.robotapp-installed-*
  touch "$STAMP"
fi
