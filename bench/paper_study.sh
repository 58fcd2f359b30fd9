#!/usr/bin/env bash
# The sample-efficiency study at the paper's settings on `pick` (issue 17), resumable across
# sessions: rows live in runs/study_pick_paper/results.csv while it runs and are copied to
# docs/results/study_pick_paper/results.csv and committed (that file alone) as they come.
# A new session resumes from the committed rows. One engine thread per run by default (so it
# can share a 2-core machine with other work): THREADS=2 bash bench/paper_study.sh for both.
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/study_pick_paper
kept=docs/results/study_pick_paper/results.csv
mkdir -p "$out" "$(dirname "$kept")"
# The study's data set is pinned (docs/results/study_pick_paper/pick.h5.gz, its sha256 below):
# the expert has changed since it was generated (the pick grasp's squeeze, issue 11), and
# every row must come from the same demonstrations.
pinned=docs/results/study_pick_paper/pick.h5.gz
sha=4e98a29b40cdd174454fbb093cc1680799caf7f9af237244f45ab393e1576c41
mkdir -p data
[ -f data/pick.h5 ] || gunzip -c "$pinned" > data/pick.h5
if [ "$(sha256sum data/pick.h5 | cut -d' ' -f1)" != "$sha" ]; then
  echo "data/pick.h5 is not the study's data set (sha256 $sha); move it away and rerun" >&2
  exit 1
fi
if [ -f "$kept" ] && [ ! -f "$out/results.csv" ]; then cp "$kept" "$out/results.csv"; fi
commit_rows() {
  if [ -f "$out/results.csv" ] && ! cmp -s "$out/results.csv" "$kept"; then
    cp "$out/results.csv" "$kept"
    git add "$kept"
    git commit -q -m "study (pick, paper settings): $(($(wc -l < "$kept") - 1)) runs done" -- "$kept" \
      || true
  fi
}
( while sleep 120; do commit_rows; done ) &
watcher=$!
trap 'kill $watcher 2>/dev/null || true; commit_rows' EXIT
# The policies of the Rust engine first (minutes per run), then EEF-GF (the paper's strongest
# baseline; Rust engine, ~1.2x an NGF epoch), then the torch-only recurrent ones (hours per
# run at N = 80): the central comparison fills in before the slow cells.
for policies in "ngf rmp nn" "eef_gf" "lstm ndp"; do
  # shellcheck disable=SC2086
  ngf study --task pick --data data/pick.h5 --demos 10 30 60 80 --seeds 5 --epochs 2000 \
    --policies $policies --threads "${THREADS:-1}" -o "$out"
done
