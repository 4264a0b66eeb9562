#!/usr/bin/env bash
# The shift matrix of docs/evaluation.md ("Under changed conditions"): one checkpoint evaluated under
# each changed condition (`tenon eval --shift`), rows RT, FT, circular and rectangular, and a
# markdown table of the success rates.
#   bash scripts/shift_matrix.sh CHECKPOINT [EPISODES per row, default 200] [SEED, default 20000]
set -euo pipefail
cd "$(dirname "$0")/.."
ckpt=${1:?give a checkpoint, e.g. train-run/best.ckpt}
episodes=${2:-200}
seed=${3:-20000}
tenon=${TENON:-target/release/tenon}
[ -x "$tenon" ] || cargo build --release -p tenon-cli
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# name|shift file (\n for new lines)
conditions=(
  "nominal|"
  "friction 0.1|[sim.contact]\nfriction = 0.1"
  "friction 0.6|[sim.contact]\nfriction = 0.6"
  "stiffness x0.5|[env.randomization]\nstiffness_scale = [0.5, 0.5]"
  "stiffness x2|[env.randomization]\nstiffness_scale = [2.0, 2.0]"
  "hole estimate 0-1 mm off|[env]\nhole_estimate_error_mm = [0.0, 1.0]"
  "hole estimate 4.5-5 mm off|[env]\nhole_estimate_error_mm = [4.5, 5.0]"
  "grasp offset +0.5 mm (x)|[sim.grasp]\noffset_mm = [0.5, 0.0, 0.0]"
  "grasp offset -0.5 mm (y)|[sim.grasp]\noffset_mm = [0.0, -0.5, 0.0]"
  "grasp tilt +0.5 deg (roll)|[sim.grasp]\ntilt_rpy_deg = [0.5, 0.0, 0.0]"
  "grasp tilt -0.5 deg (pitch)|[sim.grasp]\ntilt_rpy_deg = [0.0, -0.5, 0.0]"
  "exposure -40%|[camera]\nexposure_gain = 0.6"
  "exposure +40%|[camera]\nexposure_gain = 1.4"
  "camera noise x3|[camera]\nnoise = 0.03"
  "F/T noise x3|[env.randomization]\nsensor_noise_scale = [3.0, 3.0]"
)
echo "| condition | RT | FT | circular | rectangular | wall s |"
echo "|---|---:|---:|---:|---:|---:|"
i=0
for c in "${conditions[@]}"; do
  name=${c%%|*}
  body=${c#*|}
  i=$((i + 1))
  file="$work/shift-$i.toml"
  printf '%b\n' "$body" > "$file"
  out="$work/eval-$i"
  start=$(date +%s)
  "$tenon" eval --checkpoint "$ckpt" --rows RT,FT,circular,rectangular --episodes "$episodes" \
    --seed "$seed" --shift "$file" --out "$out" > "$work/log-$i.txt" 2>&1 || {
    echo "| $name | failed: $(tail -n 1 "$work/log-$i.txt") | | | | |"
    continue
  }
  wall=$(( $(date +%s) - start ))
  python3 - "$out/report.json" "$name" "$wall" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
rows = {s["row"]: s for s in r["table3"] + r["table4"]}
cells = []
for k in ["RT", "FT", "circular", "rectangular"]:
    s = rows[k]
    cells.append(f"{s['successes']}/{s['attempts']} ({100 * s['successes'] / s['attempts']:.1f}%)")
print(f"| {sys.argv[2]} | " + " | ".join(cells) + f" | {sys.argv[3]} |")
PY
done
