#!/bin/bash
set -u
cd /work/main
while pgrep -f run_evals.sh >/dev/null; do sleep 10; done
B=docs/data/gpu_2026-12-25d/soup
P5676=docs/data/gpu_2026-12-25d/low_mu4v/eval_single_n1000_u5676/metrics.json
D=docs/data/gpu_2026-12-25e/soup
for tag in def_edge50 def_edge50_ttg; do
  npz=runs/soup67/$tag.npz
  echo "=== $tag $(date -u +%T)"
  python experiments/eval_export.py runs/low_mu4v $npz $D --tag $tag --steps n1000 heldout200 --base $B --base-tag soup_3642_2
  python experiments/pair_evals.py $P5676 $D/eval_single_n1000_$tag/metrics.json --by-turn 0 0.5 1 1.5 inf > $D/pair_vs_u5676_$tag.txt 2>&1
  python experiments/error_split.py $D/eval_single_n1000_$tag/metrics.json --out $D/error_split_$tag.md --plot $D/error_vs_command_$tag.png
  python experiments/duration_probe.py --policy $npz --out $D/duration_probe_$tag
  echo "=== done $tag $(date -u +%T)"
done
