#!/usr/bin/env bash
# The learner benchmark side by side with its PyTorch peer, in one run on one machine:
# `cargo bench -p tenon-agent` (tenon's own kernels and burn-flex), then the peer
# (../shared/peers/pytorch_dqn_bench.py, same shapes and losses) on 1 and 2 threads.
#
#   scripts/learner_bench.sh [--quick]
#
# The peer runs in a venv (.venv-torch, or $TENON_TORCH_VENV) with torch 2.13.0 from PyPI,
# installed on first use. Prints markdown tables with the same columns for every learner.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${TENON_TORCH_VENV:-.venv-torch}"
peer="${TENON_PEER_SCRIPT:-../shared/peers/pytorch_dqn_bench.py}"
quick=()
if [ "${1:-}" = "--quick" ]; then quick=(--quick); fi
if [ ! -f "$peer" ]; then
  echo "the PyTorch peer $peer is missing; set TENON_PEER_SCRIPT" >&2
  exit 1
fi
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --disable-pip-version-check torch==2.13.0 numpy
cargo bench -p tenon-agent --bench agent -- "${quick[@]}"
for threads in 1 2; do
  echo
  echo "PyTorch $("$venv/bin/python" -c 'import torch; print(torch.__version__)'), $threads thread(s):"
  echo
  echo "| network | params | update ms p50 | update ms p99 | decision ms p50 | decision ms p99 |"
  echo "|---|---|---|---|---|---|"
  for net in fast paper; do
    out="$("$venv/bin/python" "$peer" "$net" "$threads")"
    up="$(grep UPDATE_MS <<<"$out" | sed -E 's/.*p50=([0-9.]+) p99=([0-9.]+).*/\1 | \2/')"
    de="$(grep DECISION_MS <<<"$out" | sed -E 's/.*p50=([0-9.]+) p99=([0-9.]+).*/\1 | \2/')"
    echo "| $net | - | $up | $de |"
  done
done
