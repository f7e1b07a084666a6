#!/usr/bin/env bash
# Materialize the dedupe assets (dtw_distances -> trajectory_clusters -> representatives)
# for every source partition, N partitions at a time, on this machine.
#   FINEVLA_CONFIG=finevla.yaml workflows/dedupe_backfill.sh [parallel_partitions]
# Each run uses FINEVLA_DTW_THREADS (default: all cores / parallel_partitions) for the DTW.
set -euo pipefail
cd "$(dirname "$0")/.."
PAR="${1:-1}"
export FINEVLA_DTW_THREADS="${FINEVLA_DTW_THREADS:-$(( $(nproc) / PAR > 0 ? $(nproc) / PAR : 1 ))}"
.venv/bin/python -c "from finevla_pipeline.config import load_config; print('\n'.join(s.name for s in load_config().sources))" |
  xargs -P "$PAR" -I{} .venv/bin/dagster asset materialize -m finevla_pipeline.definitions \
    --select dtw_distances,trajectory_clusters,representatives --partition {}
