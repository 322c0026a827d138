#!/usr/bin/env bash
# The CPU checks of an exported policy after a GPU job, in one go (~5 minutes on 2 cores):
#   bash experiments/cpu_eval.sh POLICY.npz OUT_DIR [N_PER_GROUP (default 16)]
# writes OUT_DIR/{eval_single/, velocity_probe.txt, demo/, hardware/, summary.txt}: the single
# point-to-point protocol in MJX (CPU), the mean-velocity gain probe, the demo script in CPU MuJoCo and
# the hardware-style protocol (1 kHz PD, sensor noise and delay) through the deploy controller.
set -eu
[ $# -ge 2 ] || { echo "usage: $0 POLICY.npz OUT_DIR [N_PER_GROUP]" >&2; exit 2; }
P=$1; O=$2; N=${3:-16}
[ -f "$P" ] || { echo "$0: policy file $P does not exist" >&2; exit 2; }
mkdir -p "$O"
T0=$(date +%s); stamp() { echo "[cpu_eval +$(( $(date +%s) - T0 ))s] $*"; }
stamp "eval single --n $N"
p2p-mjx eval single --policy "$P" --n "$N" --out "$O/eval_single" > "$O/eval_single.log" 2>&1
stamp "velocity probe"
python experiments/velocity_probe.py --policy "$P" --n 8 > "$O/velocity_probe.txt" 2>&1
stamp "demo"
p2p-mjx demo --policy "$P" --out "$O/demo" > "$O/demo.log" 2>&1
stamp "eval hardware"
p2p-mjx eval hardware --policy "$P" --out "$O/hardware" --workers "$(nproc)" > "$O/hardware.log" 2>&1
stamp "done"
{
  echo "# $P ($(date -u +%F), $(git log -1 --format=%h 2>/dev/null))"
  cat "$O/eval_single/table.md"; echo
  tail -n 12 "$O/velocity_probe.txt"; echo
  tail -n 14 "$O/demo.log"; echo
  cat "$O/hardware/table.md"
} | tee "$O/summary.txt"
