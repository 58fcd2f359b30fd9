#!/usr/bin/env bash
# The sample-efficiency studies at the paper's settings (issue 17), resumable across sessions:
# pick, push and tray, and the network-size ablation on pick at N = 30 (Appendix J). Each
# study's rows live in runs/study_NAME/results.csv while it runs and are copied to
# docs/results/study_NAME/results.csv and committed (those files alone) as they come; a new
# session resumes from the committed rows. One engine thread per run by default (so it can
# share a 2-core machine with other work): THREADS=2 bash bench/paper_study.sh for both, or
# JOBS=2 for two runs at once (one per core; the local process pool of `ngf study --jobs`),
# or start it twice (one per core): each `ngf study` claims the run it trains, so the two
# share the queue's runs, and the second goes on to the next study while the first finishes
# the last run of one. A killed run resumes from its last checkpoint (every 50 epochs).
#
# The studies run on a pinned engine: the code of ENGINE_COMMIT, built once into
# runs/engine-COMMIT (its own Python package and Rust extension) and put first on PYTHONPATH,
# whatever main holds now. Every row then comes from the same arithmetic (a run's 2000 epochs
# of back-propagation through time amplify a change in rounding into a different policy), so
# the tables can change the engine's order of operations (issue 15) without mixing rows of two
# engines. A new engine for the study means a new commit here and rerunning it from scratch.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p data runs
# 4369dfe (branch study-engine, merged into main's history so that a clone has it): 027e0fc,
# the code that made every row until 2026-12-24 ~12:14 UTC, plus resumable runs (each run
# checkpoints every 50 epochs and a killed run resumes from there to the same row; sequential
# studies claim their runs, so the queue and a second `ngf study` on the other core share a
# folder). Only the study's bookkeeping differs: the Rust sources are 027e0fc's (its built
# extension is the one copied in), and short pick runs of ngf, eef_gf and lstm gave rows equal
# to the last digit on both engines, uninterrupted and killed + resumed. So the rows of the two
# are one engine's. (027e0fc itself: every change since the first row kept the engine's and
# the runtime's bits, checked by comparing rollouts, losses and gradients.)
ENGINE_COMMIT=${ENGINE_COMMIT:-4369dfe}
engine=runs/engine-$ENGINE_COMMIT
exec 9> runs/engine.lock
flock 9 # a second copy started at the same time waits for the first one's build
if [ ! -f "$engine/python/ngf_rt/_core.abi3.so" ]; then
  echo "paper_study: building the pinned engine $ENGINE_COMMIT in $engine (once)"
  rm -rf "$engine" && mkdir -p "$engine"
  git archive "$ENGINE_COMMIT" | tar -x -C "$engine"
  (cd "$engine" && CARGO_TARGET_DIR="$PWD/target" cargo build -q --release -p ngf-rt-py)
  cp "$engine/target/release/lib_core.so" "$engine/python/ngf_rt/_core.abi3.so.tmp"
  mv "$engine/python/ngf_rt/_core.abi3.so.tmp" "$engine/python/ngf_rt/_core.abi3.so"
  rm -rf "$engine/target"
fi
flock -u 9
export PYTHONPATH="$PWD/$engine/python${PYTHONPATH:+:$PYTHONPATH}"
# Provenance: the same engine gives the same bits on one machine (tested), not across CPUs or
# torch builds (the tray NGF seed 0 row, made on an Intel Xeon, fails at epoch 874 instead of
# 729 on an AMD EPYC with torch 2.16.0), so every start records where the rows that follow run.
# One known cause is pinned: numpy's OpenBLAS picks its kernels by CPU, and the hand PCA's SVD
# differs between its SkylakeX and Zen kernels (`python bench/bits_fingerprint.py`,
# docs/results/fingerprint/); its Haswell kernels run on every AVX2 CPU and give the Zen bits,
# i.e. those of every row made on the AMD machine.
export OPENBLAS_CORETYPE=${OPENBLAS_CORETYPE:-Haswell}
python3 -c "import ngf_rt, sys; sys.exit(0 if ngf_rt.__file__.startswith('$PWD/$engine/') else 'paper_study: ngf_rt does not come from the pinned engine: ' + ngf_rt.__file__)"
# Each task's data set is pinned (docs/results/study_TASK_paper/TASK.h5.gz, its sha256 here):
# the expert changes over time (the pick grasp's squeeze, issue 11), and every row of a study
# must come from the same demonstrations.
pinned_data() {
  local task=$1 sha=$2
  local gz=docs/results/study_${task}_paper/$task.h5.gz
  [ -f "data/$task.h5" ] || gunzip -c "$gz" > "data/$task.h5"
  if [ "$(sha256sum "data/$task.h5" | cut -d' ' -f1)" != "$sha" ]; then
    echo "data/$task.h5 is not the $task study's data set (sha256 $sha); move it away and rerun" >&2
    exit 1
  fi
}
pinned_data pick 4e98a29b40cdd174454fbb093cc1680799caf7f9af237244f45ab393e1576c41
pinned_data push 168dd93308d361caab3d32833788c7498403e8b6c8fb8de3a194074c9a745542
pinned_data tray c60eb9ffcc92585becced9290377f42b552136f4f0db6c0dd64c29cb2717cffe
studies="pick_paper push_paper tray_paper pick_sizes"
for s in $studies; do
  mkdir -p "runs/study_$s" "docs/results/study_$s"
  kept=docs/results/study_$s/results.csv
  if [ -f "$kept" ] && [ ! -f "runs/study_$s/results.csv" ]; then cp "$kept" "runs/study_$s/results.csv"; fi
  {
    git rev-parse "$ENGINE_COMMIT"
    echo "# 027e0fc's arithmetic plus resumable runs (bench/paper_study.sh); the rows made before its first line in study_provenance.txt came from 027e0fc itself"
  } > "docs/results/study_$s/engine.txt"
done
commit_rows() {
  local changed=() msg=()
  for s in $studies; do
    local rows=runs/study_$s/results.csv kept=docs/results/study_$s/results.csv
    if [ -f "$rows" ] && ! cmp -s "$rows" "$kept"; then
      cp "$rows" "$kept"
      git add "$kept" "docs/results/study_$s/engine.txt"
      changed+=("$kept" "docs/results/study_$s/engine.txt")
      msg+=("$s $(($(wc -l < "$kept") - 1))")
    fi
  done
  if [ ${#changed[@]} -gt 0 ]; then
    changed+=(docs/results/study_provenance.txt)
    git commit -q -m "study (paper settings): runs done: ${msg[*]}" -- "${changed[@]}" || true
  fi
}
{
  printf '%s engine %s cpu "%s" torch %s openblas %s rows' "$(date -u +%FT%TZ)" "$ENGINE_COMMIT" \
    "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')" \
    "$(python3 -c 'import torch; print(torch.__version__)')" "$OPENBLAS_CORETYPE"
  for s in $studies; do
    rows=runs/study_$s/results.csv
    printf ' %s=%s' "$s" "$(if [ -f "$rows" ]; then echo $(($(wc -l < "$rows") - 1)); else echo 0; fi)"
  done
  echo
} >> docs/results/study_provenance.txt
git add docs/results/study_provenance.txt
( while sleep 120; do commit_rows; done ) &
watcher=$!
trap 'kill $watcher 2>/dev/null || true; commit_rows' EXIT
# One `ngf study` call; a failed call is reported and the queue goes on (its rows so far are
# kept, and the next session retries it).
study() {
  local name=$1
  shift
  ngf study "$@" --seeds 5 --epochs 2000 --threads "${THREADS:-1}" --jobs "${JOBS:-1}" \
    --checkpoint-every 50 -o "runs/study_$name" \
    || echo "paper_study: study $name failed (exit $?): $*" >&2
}
four=(--demos 10 30 60 80)
# The order completes one task before the next, the central comparison first: pick's policies
# of the Rust engine (minutes to half an hour per run), EEF-GF (the paper's strongest
# baseline), then the torch-only recurrent and movement-primitive policies, so that pick's Fig.
# 4a is whole even if the study is cut short; then push and tray the same way, and last the
# Appendix J size ablation. lstm and ndp train in float32, torch's default (as the paper's
# baselines presumably did; the fabric policies are float64 by the spec): 1.8x faster for the
# LSTM (3.6 -> 2.0 s per epoch at N = 80, its time goes to float64 matrix products). The one
# float64 lstm row made before this (pick N = 10 seed 0) is kept apart in
# docs/results/study_pick_paper/lstm_float64.csv.
study pick_paper --task pick --data data/pick.h5 "${four[@]}" --policies ngf rmp nn
study pick_paper --task pick --data data/pick.h5 "${four[@]}" --policies eef_gf
study pick_paper --task pick --data data/pick.h5 "${four[@]}" --policies lstm ndp --dtype float32
study push_paper --task push --data data/push.h5 "${four[@]}" --policies ngf rmp nn
study tray_paper --task tray --data data/tray.h5 --demos 6 --policies ngf rmp nn eef_gf
study tray_paper --task tray --data data/tray.h5 --demos 6 --policies lstm ndp --dtype float32
study push_paper --task push --data data/push.h5 "${four[@]}" --policies eef_gf
study push_paper --task push --data data/push.h5 "${four[@]}" --policies lstm ndp --dtype float32
# push's runtime policies in closed loop in MuJoCo (Fig. 4's success and safe rates; resumable,
# one copy at a time under the lock, with this checkout's simulation rather than the pinned
# engine's; pick's pinned data set cannot be evaluated so: its own replays lift the box in no
# scene, README)
flock runs/sim.lock env -u PYTHONPATH python3 bench/paper_study_sim.py --task push \
  || echo "paper_study: the push closed-loop evaluation failed" >&2
commit_rows
git commit -q -m "study (paper settings): push closed-loop rates" -- docs/results/study_push_paper/sim* || true
# Appendix J on pick at N = 30: Table 4's sizes; the cells whose networks are Table 2's (ngf
# and rmp "median", nn "large") are the main study's N = 30 rows, not run twice
study pick_sizes --task pick --data data/pick.h5 --demos 30 --policies ngf rmp --sizes small large
study pick_sizes --task pick --data data/pick.h5 --demos 30 --policies nn --sizes small median
