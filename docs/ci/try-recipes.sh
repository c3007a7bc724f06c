#!/usr/bin/env bash
# Tries the scheduler recipes of docs/ci on this machine: each recipe's own shard and merge
# command lines, read out of its file, run here once per shard with the variables that
# scheduler sets (GitHub's matrix value, GitLab's CI_NODE_INDEX/CI_NODE_TOTAL, Slurm's
# SLURM_ARRAY_TASK_ID/COUNT through a stand-in `sbatch`, Kubernetes' JOB_COMPLETION_INDEX),
# then checks that every merge's suite.json is the unsharded run's, byte for byte.
#
#   bash docs/ci/try-recipes.sh [OSPREY] [SEEDS]   (default: target/release/osprey, 1..20)
#
# SEEDS replaces each recipe's seed range, so the try takes a minute rather than an hour;
# the image's /opt/osprey (its WORKDIR) is this checkout and the shared volume a temp dir.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
osprey="$(realpath "${1:-$repo/target/release/osprey}")"
seeds="${2:-1..20}"
work="$(mktemp -d)"
bin="$work/bin"; mkdir -p "$bin"; ln -s "$osprey" "$bin/osprey"; ln -s "$osprey" "$work/osprey"
export PATH="$bin:$PATH"
cd "$repo"

# One recipe's commands as shell lines: python reads the YAML / the script.
lines() { python3 - "$@" <<'PY'
import re, sys, yaml
kind, path, seeds = sys.argv[1], sys.argv[2], sys.argv[3]
def fix(s):
    s = " ".join(s.split())
    return re.sub(r"--seeds \S+", "--seeds " + seeds, s)
if kind == "github":
    jobs = yaml.safe_load(open(path))["jobs"]
    shards = jobs["suite"]["strategy"]["matrix"]["shard"]
    run = [s["run"] for s in jobs["suite"]["steps"] if "sitl" in s.get("run", "")][0]
    for i in shards:
        print(fix(run.replace("${{ matrix.shard }}", str(i))))
    print(fix([s["run"] for s in jobs["merge"]["steps"] if "merge" in s.get("run", "")][0]))
elif kind == "gitlab":
    y = yaml.safe_load(open(path))
    n = y["suite"]["parallel"]
    for i in range(1, n + 1):
        for l in y["suite"]["script"]:
            print(f"CI_NODE_INDEX={i} CI_NODE_TOTAL={n}; " + fix(l))
    for l in y["merge"]["script"]:
        print(fix(l))
elif kind == "k8s":
    shard, merge = path.split(",")
    j = yaml.safe_load(open(shard))
    n = j["spec"]["completions"]
    a = j["spec"]["template"]["spec"]["containers"][0]["args"][0]
    for i in range(n):
        print(f"JOB_COMPLETION_INDEX={i}; " + fix(a))
    print(fix(yaml.safe_load(open(merge))["spec"]["template"]["spec"]["containers"][0]["args"][0]))
PY
}

# The reference: the unsharded run of each suite.
reference() {
  local suite="$1" out="$work/ref-$(basename "$1" .toml)"
  osprey sitl --fast --suite "$suite" --seeds "$seeds" --log-dir "$out" >/dev/null 2>&1 || test $? -eq 1
  echo "$out/suite.json"
}
same() {
  if cmp -s "$1" "$2"; then echo "  $3: suite.json identical to the unsharded run's"
  else echo "try-recipes: $3: merged suite.json differs from the unsharded run's"; exit 1; fi
}

echo "== GitHub Actions (docs/ci/github-actions.yml)"
d="$work/github"; mkdir -p "$d"; ref=$(reference sitl/suites/builtin.toml)
(cd "$d" && ln -s "$repo/sitl" sitl && ln -s "$osprey" osprey \
  && lines github "$repo/docs/ci/github-actions.yml" "$seeds" | while read -r l; do
  # The merge job's download-artifact step: every shard-N artifact into shards/shard-N.
  case "$l" in *" merge "*) mkdir -p shards && cp -r out/shard-* shards/;; esac
  echo "  \$ $l"; bash -ec "$l" >/dev/null 2>&1; done)
same "$ref" "$d/suite/suite.json" github

echo "== GitLab CI (docs/ci/gitlab-ci.yml)"
d="$work/gitlab"; mkdir -p "$d"
(cd "$d" && lines gitlab "$repo/docs/ci/gitlab-ci.yml" "$seeds" | sed "s#/opt/osprey/#$repo/#g" | while read -r l; do
  echo "  \$ $l"; bash -ec "$l" >/dev/null 2>&1; done)
same "$ref" "$d/suite/suite.json" gitlab

echo "== Kubernetes Indexed Job (docs/ci/k8s-indexed-job.yaml, k8s-merge-job.yaml)"
d="$work/k8s"; mkdir -p "$d/campaign"; ref_mc=$(reference sitl/suites/monte-carlo.toml)
lines k8s "$repo/docs/ci/k8s-indexed-job.yaml,$repo/docs/ci/k8s-merge-job.yaml" "$seeds" \
  | sed "s#/campaign#$d/campaign#g" | while read -r l; do
  echo "  \$ $l"; bash -ec "$l" >/dev/null 2>&1; done
same "$ref_mc" "$d/campaign/suite/suite.json" k8s

echo "== Slurm job array (docs/ci/slurm.sh), with a stand-in sbatch"
d="$work/slurm"; mkdir -p "$d"
cat >"$bin/sbatch" <<'SB'
#!/usr/bin/env bash
# Runs what sbatch would queue, at once: --array=A-B as tasks A..B with Slurm's variables.
array=""; wrap=""
for a in "$@"; do case "$a" in --array=*) array="${a#--array=}";; --wrap=*) wrap="${a#--wrap=}";; esac; done
if [ -n "$array" ]; then
  lo="${array%-*}"; hi="${array#*-}"
  for i in $(seq "$lo" "$hi"); do SLURM_ARRAY_TASK_ID=$i SLURM_ARRAY_TASK_COUNT=$((hi - lo + 1)) bash -ec "$wrap" >/dev/null 2>&1; done
  echo 4242
else
  bash -ec "$wrap" >/dev/null 2>&1
fi
SB
chmod +x "$bin/sbatch"
(cd "$d" && ln -s "$repo/sitl" sitl && bash "$repo/docs/ci/slurm.sh" 5 "$seeds")
same "$ref_mc" "$d/campaign/suite/suite.json" slurm
rm -rf "$work"
echo "try-recipes: ok"
