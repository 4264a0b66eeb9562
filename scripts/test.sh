#!/usr/bin/env bash
# The project's test command: formatting, lints and the whole test suite.
# Installs what it needs: the Rust toolchain (rustup, rustfmt, clippy) if missing, and a Python
# venv with the peer tools the tests check against (TensorBoard reads our event files; the
# unmodified ur_rtde library drives the UR emulator; minimalmodbus reads the FT 300 emulator, netft the Net F/T one;
# rerun-sdk reads back the `--rerun` recordings),
# and a second venv for the Python package's tests (pytest, Gymnasium, numpy, PyTorch with
# safetensors, Stable-Baselines3, Minari).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v cargo >/dev/null 2>&1 && [ -x "$HOME/.cargo/bin/cargo" ]; then
  export PATH="$HOME/.cargo/bin:$PATH"
fi
if ! command -v cargo >/dev/null 2>&1; then
  # A fresh machine without Rust: install the stable toolchain for this user.
  curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
  export PATH="$HOME/.cargo/bin:$PATH"
fi
if command -v rustup >/dev/null 2>&1; then
  rustup component add rustfmt clippy >/dev/null 2>&1 || true
fi
# libclang for the V4L2 camera bindings (the `v4l` feature, which CI builds and tests).
if ! dpkg -s libclang-dev >/dev/null 2>&1; then
  SUDO=""
  if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get install -y -q libclang-dev >/dev/null || {
    $SUDO apt-get update -q >/dev/null && $SUDO apt-get install -y -q libclang-dev >/dev/null
  }
fi
# Peer tools, pinned, in a venv of the project's own.
if [ ! -x .venv-peers/bin/python ]; then
  python3 -m venv .venv-peers
fi
.venv-peers/bin/pip install --quiet --disable-pip-version-check tensorboard==2.22.0 ur-rtde==1.6.5 minimalmodbus==2.1.1 pyserial==3.5 netft==2.0.1 \
  rerun-sdk==0.36.3
export TENON_PEER_PYTHON="$PWD/.venv-peers/bin/python"
# A clean checkout gains nothing from incremental compilation, which took 7 GB of a target
# folder that repeated runs had grown to 24 GB; set CARGO_INCREMENTAL=1 to keep it for
# repeated local runs.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
# The tests' scratch folders go under one temporary folder of this run, removed at the end
# whatever the outcome (many tests name theirs by process id and never remove them: each run
# left dozens more in /tmp).
TENON_TEST_TMP="$(mktemp -d "${TMPDIR:-/tmp}/tenon-test.XXXXXX")"
trap 'rm -rf "$TENON_TEST_TMP"' EXIT
export TMPDIR="$TENON_TEST_TMP"
# Each step's time goes to the log, so that a slow CI run says where its minutes went.
step() {
  local start=$SECONDS
  "$@"
  echo "== $((SECONDS - start)) s: $*" >&2
}
cargo fmt --all -- --check
python3 scripts/check_module_cycles.py --self-test
python3 scripts/check_module_cycles.py
# The `rerun` feature (the rerun SDK for `--rerun` recordings, not in the default build) is on
# in the workspace's lint and test runs, so that its crates are built once; the v4l line lints
# tenon-cli without it.
step cargo clippy --workspace --all-targets --features tenon-cli/rerun -- -D warnings
step cargo clippy -p tenon-cli -p tenon-camera --features tenon-cli/v4l,tenon-camera/v4l --all-targets -- -D warnings
step env RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
step cargo test --workspace --features tenon-cli/rerun
step cargo test -p tenon-camera --features v4l
# The Python package (python/): built by pip (maturin, from PyPI) into a venv of its own, as a
# user installs it, and its tests run on the installed package from outside the source tree.
if [ ! -x .venv-py/bin/python ]; then
  python3 -m venv .venv-py
fi
# torch is the large one (a CUDA build from PyPI, about 4.7 GB installed; 82 s here from
# nothing): it is installed once, with the rest, into this one venv.
.venv-py/bin/pip install --quiet --disable-pip-version-check pytest==9.2.0 gymnasium==1.4.0 numpy==2.4.6 \
  torch==2.13.0 safetensors==0.8.0 stable-baselines3==2.9.2 minari==0.5.4 h5py==3.16.0 pillow==13.0.0
step .venv-py/bin/pip install --quiet --disable-pip-version-check ./python
(cd "$(mktemp -d)" && TENON_PY_TESTS_NEED_ALL=1 "$OLDPWD/.venv-py/bin/pytest" -q -p no:cacheprovider "$OLDPWD/python/tests")
