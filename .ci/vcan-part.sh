#!/usr/bin/env bash
# Real-SocketCAN part of CI, called by .ci/run from the repository root after .venv is built.
# Installs what the VM needs (apt: qemu-system-x86 busybox-static kmod udev iproute2 can-utils
# file; pip: virtme-ng into .cache/vcan-vm; the stock Debian kernel, pruned), then runs the
# `vcan` tests inside a qemu VM with vcan0 (no network). Exits with pytest's exit code
# (5 = no tests collected also fails CI). The hypothesis pytest plugin is disabled in the VM:
# importing it roughly doubles pytest start-up under software emulation; @given still works.
# The anyio plugin (no vcan test is async) is off for the same reason: anyio's import alone.
# -n 0: no pytest-xdist workers in the VM (each would pay that start-up again). The timeout
# (1800 s) leaves room for the pyxcp session and the rig on vcan0 beside the protocol tests.
#
# Usage: .ci/vcan-part.sh [prepare|run]: prepare = the host's steps before the boot (the VM's
# files, the compiled kernels, the bytecode), run = the boot and the tests; no argument: both.
# .ci/run calls them apart: nothing else may compile numba kernels while prepare writes the
# caches (numba's cache index is rewritten without a lock: a lost entry of the guest's kernels
# would make the guest compile them, for minutes), and its background jobs start in between.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${VENV:-$PWD/.venv}"
phase="${1:-all}"
case "$phase" in prepare|run|all) ;; *) echo "usage: $0 [prepare|run]" >&2; exit 2 ;; esac
# asammdf (a test extra, for the MF4 log test on the host) hidden from the guest: python-can
# imports it with every `import can` when it is installed (its mf4 reader; an ImportError makes
# python-can go on without it), seconds natively and minutes per process under emulation.
noasammdf="$PWD/.cache/vcan-vm/no-asammdf"

if [ "$phase" != run ]; then
  t0=$(date +%s)
  tools/vcan-vm --prepare
  echo "vcan-vm: prepare took $(( $(date +%s) - t0 )) s"

  # The compiled kernels stay on: the real-time loop test needs their speed under emulation
  # (the plain-Python plant could not keep up: no sensor frames in candump's tail). numba's
  # cache is keyed on the CPU it compiled for, and compiling in the guest takes minutes per
  # kernel set under software emulation (the first vcan test took 7-9 min). So the host
  # compiles them once for numba's portable "generic" x86-64 target into the in-tree caches
  # the guest sees (NUMBA_CPU_NAME=generic on both sides: same cache key), and the guest only
  # loads them.
  t2=$(date +%s)
  NUMBA_CPU_NAME=generic "$venv/bin/python" -c '
from controller import jit
from plant_emulator import plant
assert jit.kernels() is not None and plant.compiled_kernels() is not None, "numba missing"
'
  echo "vcan-vm: kernels compiled for the generic CPU in $(( $(date +%s) - t2 )) s"
  mkdir -p "$noasammdf/asammdf"
  echo 'raise ImportError("asammdf is hidden in the vcan VM (.ci/vcan-part.sh)")' \
    > "$noasammdf/asammdf/__init__.py"
  # Bytecode for the guest, made here at the host's speed: with PYTHONDONTWRITEBYTECODE (the
  # guest's setting) a fresh clone would have no .pyc of its own code, and every Python process
  # in the guest would compile hil/, controller/, ... from source under emulation. compileall
  # writes the packages' .pyc; a collection of the vcan tests writes pytest's rewritten test
  # modules (pytest reads those where it may not write them). Both are git-ignored __pycache__.
  t3=$(date +%s)
  env -u PYTHONDONTWRITEBYTECODE "$venv/bin/python" -m compileall -q -j 0 \
    hil controller plant_emulator purekit tests
  env -u PYTHONDONTWRITEBYTECODE PYTHONPATH="$noasammdf" \
    "$venv/bin/python" -m pytest --collect-only -q -m vcan tests/vcan -n 0 \
    -p no:cacheprovider -p no:hypothesispytest -p no:anyio >/dev/null
  echo "vcan-vm: bytecode for the guest in $(( $(date +%s) - t3 )) s"
fi

rc=0
if [ "$phase" != prepare ]; then
  t1=$(date +%s)
  tools/vcan-vm --venv "$venv" --timeout "${VCAN_VM_TIMEOUT_S:-1800}" -- \
    env PYTHONPATH="$noasammdf" NUMBA_CPU_NAME=generic \
    python -m pytest -m vcan tests/vcan -n 0 -q -rs --durations=15 -p no:cacheprovider \
    -p no:hypothesispytest -p no:anyio || rc=$?
  echo "vcan-vm: VM run took $(( $(date +%s) - t1 )) s, exit code $rc"
fi
exit "$rc"
