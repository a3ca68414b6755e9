#!/usr/bin/env bash
# Runs frame_fuzzer for a bounded time: FUZZER WORK_CORPUS SEED_CORPUS SECONDS.
# New inputs go to WORK_CORPUS (in the build tree); the committed seeds are only read.
# Exits non-zero on any crash, sanitizer report or uncaught exception.
set -euo pipefail
fuzzer=$1 work=$2 seeds=$3 seconds=$4
mkdir -p "$work"
exec "$fuzzer" -max_total_time="$seconds" -seed=1 -rss_limit_mb=2048 -max_len=65536 \
  -print_final_stats=1 -artifact_prefix="$work/" "$work" "$seeds"
