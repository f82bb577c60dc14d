#!/usr/bin/env bash
# The README's diagnostic figures and one rerun recording, from the output folder of `geoalign demo`.
# usage: bash benchmarks/diagnostics.sh DEMO_OUT [FIG_DIR]   (default FIG_DIR: benchmarks/figures)
set -euo pipefail
demo=${1:?usage: bash benchmarks/diagnostics.sh DEMO_OUT [FIG_DIR]}
figs=${2:-benchmarks/figures}
g=${GEOALIGN:-.venv/bin/geoalign}
policy="$demo/policy_run/policy"
task=aloha/transparent_bottle
mkdir -p "$figs"
t() { local s=$(date +%s.%N); "$@"; echo "  ($(echo "$(date +%s.%N) - $s" | bc) s)"; }
t "$g" figures depth --ckpt "$policy" --task "$task" --seed 1000 --steps 4 --out "$figs/depth_panel.png"
t "$g" figures attention --ckpt "$policy" --task "$task" --seed 1000 --steps 4 --out "$figs/attention_panel.png"
t "$g" figures success "$demo/eval" --out "$figs/success.png"
t "$g" figures curves "$demo/policy_run" --scalars loss lr --out "$figs/training_curves.png"
rec=$(mktemp -d)
t "$g" eval --ckpt "$policy" --task "$task" --episodes 1 --seed 1000 --max-steps 40 --record 1 --out "$rec"
f="$rec/recordings/aloha_transparent_bottle_seed1000.rrd"
ls -l "$f"
"$(dirname "$g")/rerun" rrd verify "$f" 2>&1 | tail -1
rm -rf "$rec"
