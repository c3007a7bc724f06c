#!/usr/bin/env bash
# A Monte Carlo campaign on a Slurm cluster: one array task per shard, then one merge job
# once every task has ended (afterany: a shard whose checks failed still counts).
#
#   bash docs/ci/slurm.sh [SHARDS] [SEEDS]        (default 16 shards, seeds 1..1000)
#
# Each task runs `osprey` from PATH (the release binary, or the image through your site's
# container runtime) in the submission directory, which must be on a shared file system.
# Slurm tells each task its index and the array's size: SLURM_ARRAY_TASK_ID (1-based here)
# and SLURM_ARRAY_TASK_COUNT, exactly osprey's --shard I/N.
set -euo pipefail
shards="${1:-16}"
seeds="${2:-1..1000}"
suite="${SUITE:-sitl/suites/monte-carlo.toml}"
out="${OUT:-campaign}"
mkdir -p "$out/logs"
array=$(sbatch --parsable --array=1-"$shards" --cpus-per-task=2 --time=01:00:00 \
  --output="$out/logs/shard-%a.out" --job-name=osprey-shard \
  --wrap="osprey sitl --fast --suite $suite --seeds $seeds --jobs 2 \
    --shard \${SLURM_ARRAY_TASK_ID}/\${SLURM_ARRAY_TASK_COUNT} \
    --log-dir $out/shard-\${SLURM_ARRAY_TASK_ID} || test \$? -eq 1")
sbatch --dependency=afterany:"$array" --output="$out/logs/merge.out" --job-name=osprey-merge \
  --wrap="osprey sitl merge $out/shard-* --log-dir $out/suite --junit $out/suite/suite.xml"
echo "submitted array $array ($shards shards) and its merge; results in $out/suite"
