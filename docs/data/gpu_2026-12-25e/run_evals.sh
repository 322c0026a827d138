#!/bin/bash
set -u
cd /work/main
B=docs/data/gpu_2026-12-25d/soup
P5676=docs/data/gpu_2026-12-25d/low_mu4v/eval_single_n1000_u5676/metrics.json
one() {  # arm npz tag
  local arm=$1 npz=$2 tag=$3 D=docs/data/gpu_2026-12-25e/$1
  echo "=== $arm $tag $(date -u +%T)"
  python experiments/eval_export.py runs/$arm $npz $D --tag $tag --steps n1000 heldout200 --base $B --base-tag soup_3642_2
  python experiments/pair_evals.py $P5676 $D/eval_single_n1000_$tag/metrics.json --by-turn 0 0.5 1 1.5 inf > $D/pair_vs_u5676_$tag.txt 2>&1
  cat $D/pair_vs_u5676_$tag.txt
  python experiments/error_split.py $D/eval_single_n1000_$tag/metrics.json --out $D/error_split_$tag.md --plot $D/error_vs_command_$tag.png
  python experiments/duration_probe.py --policy $npz --out $D/duration_probe_$tag
  echo "=== done $arm $tag $(date -u +%T)"
}
one ttg runs/ttg/exports/policy_u1452.npz u1452
one edge50 runs/edge50/exports/policy_u686.npz u686
python experiments/average_exports.py --out runs/ttg/soup_swa.npz runs/ttg/exports/policy_u*.npz
one ttg runs/ttg/soup_swa.npz soup_swa
