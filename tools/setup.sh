#!/usr/bin/env bash
# Idempotent set-up for building and testing pbrl on a fresh Debian machine:
#   * Debian packages the Rust crates link (libhdf5-dev for hdf5-metno, pkg-config) and the plots use (fonts-dejavu-core);
#   (BROWSER=1 adds Debian's chromium, which the labelling page's browser test drives);
#   * the Python venv tools/.venv with the pinned tools/requirements.txt
#     (PBRL_VENV points elsewhere; FIXTURES=1 also installs what regenerating fixtures needs,
#     BENCH=1 the full PyTorch of the benchmark baseline into tools/.venv-torch);
#   * libtorch from the PyPI torch wheel in tools/.venv-libtorch (for pbrl-learn / pbrl;
#     CUDA=1 adds the CUDA libraries its GPU backend needs, for `--device cuda`);
#   * Ray in tools/.venv-ray (pbrl experiment --ray and its test), moto's S3 server in
#     tools/.venv-s3 (the object-storage tests); LEROBOT=1 (tools/test.sh sets it) LeRobot's
#     dataset package in tools/.venv-lerobot (the LeRobot tests);
#   * the release build of the workspace.
# Re-running it does only what is missing.
set -euo pipefail
. "$(dirname "$0")/help.sh" "${1:-}"
cd "$(dirname "$0")/.."

log() { printf '[setup] %s\n' "$*" >&2; }

missing=()
pkgs=(libhdf5-dev pkg-config fonts-dejavu-core)
# BROWSER=1 (tools/test.sh sets it): Debian's Chromium, for the labelling page's browser test,
# and Mesa's EGL with its software rasteriser, on which MuJoCo renders the page's clips offscreen
[ "${BROWSER:-0}" = 1 ] && pkgs+=(chromium libegl1 libegl-mesa0 libgl1-mesa-dri)
for pkg in "${pkgs[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ((${#missing[@]})); then
  log "installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

venv="${PBRL_VENV:-tools/.venv}"
install_reqs() { # venv requirements-file [pip flags...]
  local v="$1" req="$2" stamp="$1/.installed-$(basename "$2")"
  shift 2
  if [ -x "$v/bin/python" ] && cmp -s "$req" "$stamp"; then return; fi
  log "installing $req into $v"
  local t0=$SECONDS
  [ -x "$v/bin/python" ] || python3 -m venv "$v"
  "$v/bin/pip" install -q --disable-pip-version-check "$@" -r "$req"
  cp "$req" "$stamp"
  log "installed $req in $((SECONDS - t0)) s"
}
install_reqs "$venv" tools/requirements.txt
# libtorch (≈1.25 GB): the shared libraries of the PyPI torch wheel, found by the build
# through LIBTORCH in .cargo/config.toml; binaries get an rpath to it (crates/*/build.rs).
install_reqs tools/.venv-libtorch tools/requirements-libtorch.txt --no-deps
# a fixed path to it whatever the venv's Python version (.cargo/config.toml points here)
torch_dir=$(cd tools/.venv-libtorch && ls -d lib/python3*/site-packages/torch 2>/dev/null | head -n 1 || true)
if [ -z "$torch_dir" ]; then log "no torch package in tools/.venv-libtorch"; exit 1; fi
[ "$(readlink tools/.venv-libtorch/libtorch 2>/dev/null)" = "$torch_dir" ] || ln -sfn "$torch_dir" tools/.venv-libtorch/libtorch
# Ray (≈ 80 MB) for `pbrl experiment --ray` and its test (a local head on 127.0.0.1)
install_reqs tools/.venv-ray tools/requirements-ray.txt --no-deps
# moto's S3 server (≈ 40 MB) for the object-storage tests
install_reqs tools/.venv-s3 tools/requirements-s3.txt --no-deps
if [ "${CUDA:-0}" = 1 ]; then
  # libtorch_cuda.so's libraries (≈ 3 GB); the binaries load that backend on `--device cuda`
  install_reqs tools/.venv-libtorch tools/requirements-libtorch-cuda.txt --no-deps
fi
if [ "${LEROBOT:-0}" = 1 ]; then
  # LeRobot's dataset package (lerobot-dataset, ≈ 1.1 GB) in tools/.venv-lerobot, for
  # tools/make_lerobot_fixture.py and tools/lerobot_check.py (the LeRobot tests load our
  # exports with it). It imports torch, which is tools/.venv-libtorch's through a .pth file;
  # `import torch` loads libtorch_cuda.so, so it needs the CUDA libraries too (≈ 3 GB, the
  # same install as CUDA=1; no GPU is used).
  install_reqs tools/.venv-libtorch tools/requirements-libtorch-cuda.txt --no-deps
  lerobot_venv=tools/.venv-lerobot
  [ -x "$lerobot_venv/bin/python" ] || python3 -m venv "$lerobot_venv"
  lerobot_py=$("$lerobot_venv/bin/python" -c 'import sys; print("python%d.%d" % sys.version_info[:2])')
  lerobot_torch="$PWD/tools/.venv-libtorch/lib/$lerobot_py/site-packages"
  if [ ! -d "$lerobot_torch/torch" ]; then log "no torch for $lerobot_py in tools/.venv-libtorch"; exit 1; fi
  lerobot_pth="$lerobot_venv/lib/$lerobot_py/site-packages/pbrl-libtorch.pth"
  [ "$(cat "$lerobot_pth" 2>/dev/null)" = "$lerobot_torch" ] || echo "$lerobot_torch" > "$lerobot_pth"
  install_reqs "$lerobot_venv" tools/requirements-lerobot.txt --no-deps
fi
if [ "${FIXTURES:-0}" = 1 ]; then
  install_reqs "$venv" tools/requirements-fixtures.txt
  install_reqs tools/.venv-np1 tools/requirements-np1.txt
fi
if [ "${BENCH:-0}" = 1 ]; then
  # full PyTorch, the baseline of tools/bench_pvo.sh (4.7 GB with its CUDA libraries)
  install_reqs tools/.venv-torch tools/requirements-torch.txt --no-deps
  # roboto-mcap-codec (a Rust CDR decoder to Arrow), the second peer of tools/bench_robot.py
  install_reqs tools/.venv-bench-robot tools/requirements-bench-robot.txt --no-deps
fi

if ! command -v cargo >/dev/null; then
  log "cargo not found: install a Rust toolchain (rustup) first"; exit 1
fi
log "building (release)"
t0=$SECONDS
cargo build --release --workspace --quiet
log "built in $((SECONDS - t0)) s (set-up so far: $SECONDS s)"
