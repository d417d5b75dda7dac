#!/usr/bin/env bash
# One-time (idempotent) set-up of a fresh machine for sacmrl: Debian packages, the project-local
# Python virtualenv with PyPI's torch (which carries libtorch for the `tch` crate), and the
# `.libtorch` link that `.cargo/config.toml` points at. Safe to run again: every step checks first.
set -euo pipefail
cd "$(dirname "$0")/.."

TORCH_VERSION="2.13.0"   # tch 0.26 is built against libtorch 2.13.0
PYTHON="${PYTHON:-python3}"

log() { printf '[setup] %s\n' "$*" >&2; }

# Debian packages: only what is missing, so a warm machine does no apt work at all.
# prometheus: the server that services/sacmrl/tests/prometheus.rs runs against a local training.
need_pkgs=()
for pkg in pkg-config fonts-dejavu-core prometheus; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_pkgs+=("$pkg")
done
if ((${#need_pkgs[@]})); then
  if [ "$(id -u)" -eq 0 ]; then
    log "installing Debian packages: ${need_pkgs[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >/dev/null
  else
    log "missing Debian packages (${need_pkgs[*]}); run as root or install them with sudo"
    exit 1
  fi
fi

# Python virtualenv with torch (~4.7 GB, ~80 s on a warm pip cache).
if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$PYTHON" -m venv .venv
fi
if ! .venv/bin/python -c "import torch, sys; sys.exit(0 if torch.__version__.split('+')[0] == '$TORCH_VERSION' else 1)" 2>/dev/null; then
  log "installing torch==$TORCH_VERSION into .venv (libtorch for tch)"
  .venv/bin/pip install --quiet --progress-bar off "torch==$TORCH_VERSION"
fi
torch_dir=$(.venv/bin/python -c "import torch, pathlib; print(pathlib.Path(torch.__file__).parent)" 2>/dev/null)
if [ "$(readlink .libtorch 2>/dev/null || true)" != "$torch_dir" ]; then
  ln -sfn "$torch_dir" .libtorch
fi
log "libtorch: $torch_dir"

# >>> external simulator example (examples/external_simulator): its Python packages in .venv >>>
# Pinned; installed only when a pin is missing or differs (protobuf pinned to what grpcio-tools'
# generated code needs).
example_py_pkgs=(grpcio==1.76.0 grpcio-tools==1.76.0 protobuf==6.33.5 numpy==2.2.6)
if ! .venv/bin/python - "${example_py_pkgs[@]}" 2>/dev/null <<'PY'
import sys
from importlib.metadata import version
sys.exit(0 if all(version(n) == v for n, v in (a.split("==") for a in sys.argv[1:])) else 1)
PY
then
  log "installing the external simulator example's Python packages: ${example_py_pkgs[*]}"
  .venv/bin/pip install --quiet --progress-bar off "${example_py_pkgs[@]}"
fi
# <<< external simulator example <<<

# >>> the Python package (python/: sacmrl's simulator and policies from Python) >>>
# Its pinned tools and test dependencies in .venv, installed only when a pin is missing or
# differs; then the abi3 wheel, built by maturin and installed into .venv only when a source it
# is built from changed since the last build (a hash of those files, kept in .venv), so a warm
# machine does no Rust work here at all.
python_pkgs=(maturin==1.16.0 gymnasium==1.4.0 pettingzoo==1.28.0 stable-baselines3==2.9.2
  pytest==9.2.0 safetensors==0.8.0)
if ! .venv/bin/python - "${python_pkgs[@]}" 2>/dev/null <<'PY'
import sys
from importlib.metadata import version
sys.exit(0 if all(version(n) == v for n, v in (a.split("==") for a in sys.argv[1:])) else 1)
PY
then
  log "installing the Python package's tools and test dependencies: ${python_pkgs[*]}"
  .venv/bin/pip install --quiet --progress-bar off "${python_pkgs[@]}"
fi
wheel_stamp=.venv/.sacmrl-wheel.sha256
wheel_hash=$(find python crates Cargo.toml Cargo.lock configs/train.toml configs/scenarios \
    -type f \( -name '*.rs' -o -name '*.toml' -o -name '*.py' -o -name '*.pyi' -o -name 'Cargo.lock' \
    -o -name 'py.typed' \) -not -path 'python/tests/*' -print0 \
  | LC_ALL=C sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)
if [ "$(cat "$wheel_stamp" 2>/dev/null || true)" != "$wheel_hash" ] \
  || ! .venv/bin/python -c "import sacmrl._core" 2>/dev/null; then
  log "building the sacmrl Python wheel (maturin, release) and installing it into .venv"
  rm -f target/wheels/sacmrl-*.whl
  .venv/bin/maturin build --quiet --release --locked -m python/Cargo.toml -o target/wheels >&2
  .venv/bin/pip install --quiet --progress-bar off --force-reinstall --no-deps target/wheels/sacmrl-*.whl
  echo "$wheel_hash" > "$wheel_stamp"
fi
# <<< the Python package <<<
