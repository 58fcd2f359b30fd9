#!/usr/bin/env bash
# Start the paper study in the background, one copy of bench/paper_study.sh per core (they
# share the queue's runs by claims, and each resumes a killed run from its checkpoint), each
# detached from this shell so that it outlives it:
#
#   bash bench/paper_study_start.sh [COPIES]     # default: one per core
#
# Logs: runs/paper_study.log (first copy), runs/paper_study_K.log (the K-th). Watch with
# `ngf study ARGS --status`; stop with `pkill -f bench/paper_study.sh; pkill -f "ngf study"`
# (the runs resume from their checkpoints at the next start).
set -euo pipefail
cd "$(dirname "$0")/.."
copies=${1:-$(nproc)}
mkdir -p runs
if pgrep -f "bash bench/paper_study.sh" > /dev/null; then
  echo "paper_study_start: copies are already running:" >&2
  pgrep -af "bash bench/paper_study.sh" >&2
  exit 1
fi
for k in $(seq 1 "$copies"); do
  log=runs/paper_study.log
  [ "$k" -gt 1 ] && log=runs/paper_study_$k.log
  JOBS=1 nohup setsid bash bench/paper_study.sh >> "$log" 2>&1 < /dev/null &
  echo "paper_study_start: copy $k (pid $!) -> $log"
  sleep 20 # the first copy builds the pinned engine (under a lock) and claims its run first
done
