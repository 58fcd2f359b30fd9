#!/usr/bin/env bash
# The paper's closed-loop experiments in MuJoCo (issue 11), small scale, on one core:
# the tray table (Table 1: NGF on 6 tray demonstrations, the nine test yaws) and reactivity
# (Appendix H: the box moved 5 cm at t = 1 s) for ngf, rmp and nn trained on 30 pick demos.
# Results: docs/results/sim/*.json (one record per episode) and the printed tables.
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/sim_pick
res=docs/results/sim
mkdir -p "$out" "$res"
[ -f "$out/pick.h5" ] || ngf demos generate --task pick --n 30 --test 10 --seed 0 -o "$out/pick.h5"
[ -f "$out/tray.h5" ] || ngf demos generate --task tray --n 6 --test 9 --seed 0 -o "$out/tray.h5"
[ -f "$out/tray_ngf/policy.safetensors" ] || ngf train --data "$out/tray.h5" --policy ngf \
  --epochs 700 --eval-every 350 --threads 1 -o "$out/tray_ngf" \
  $( [ -d "$out/tray_ngf/checkpoints" ] && echo --resume "$out/tray_ngf/checkpoints")
ngf sim eval "$out/tray_ngf/policy.safetensors" --data "$out/tray.h5" --attempts 2 \
  --json "$res/tray_ngf.json" 2>/dev/null | tail -4
for pol in ngf rmp nn; do
  [ -f "$out/$pol/policy.safetensors" ] || ngf train --data "$out/pick.h5" --policy "$pol" \
    --demos 30 --epochs 400 --eval-every 100 --threads 1 -o "$out/$pol"
  ngf sim eval "$out/$pol/policy.safetensors" --data "$out/pick.h5" --attempts 2 \
    --json "$res/pick_$pol.json" 2>/dev/null | tail -2
  ngf sim eval "$out/$pol/policy.safetensors" --data "$out/pick.h5" --attempts 2 \
    --move-object 0.05 0 --at 1.0 --json "$res/pick_${pol}_moved.json" 2>/dev/null | tail -2
done
