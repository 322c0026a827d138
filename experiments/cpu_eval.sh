#!/usr/bin/env bash
# The CPU checks of an exported policy after a GPU job, in one go (163-204 s on the 2-core CPU, 2026-12-16):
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
step() {  # step NAME LOG CMD...: run CMD with its output in LOG; on failure show LOG's tail and stop
  local name=$1 log=$2; shift 2
  stamp "$name"
  "$@" > "$log" 2>&1 || { tail -n 20 "$log" >&2; echo "$0: $name failed (log: $log)" >&2; exit 1; }
}
step "eval single --n $N" "$O/eval_single.log" p2p-mjx eval single --policy "$P" --n "$N" --out "$O/eval_single"
step "velocity probe" "$O/velocity_probe.txt" python experiments/velocity_probe.py --policy "$P" --n 8
step "demo" "$O/demo.log" p2p-mjx demo --policy "$P" --out "$O/demo"
step "eval hardware" "$O/hardware.log" p2p-mjx eval hardware --policy "$P" --out "$O/hardware" --workers "$(nproc)"
stamp "done"
{
  echo "# $P ($(date -u +%F), $(git log -1 --format=%h 2>/dev/null))"
  cat "$O/eval_single/table.md"; echo
  tail -n 12 "$O/velocity_probe.txt"; echo
  tail -n 14 "$O/demo.log"; echo
  cat "$O/hardware/table.md"
} | tee "$O/summary.txt"
