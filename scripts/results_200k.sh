#!/usr/bin/env bash
# The 200k-agent-step comparison of docs/RESULTS.md (measurement fixes, death ablation, precision check):
# trainings two at a time, one torch thread each, then every final model evaluated over 50 battles under both
# protocols. Runs live outside the checkout ($RUNS, default ~/coolman_runs/200k) and are skipped when finished.
# Usage: bash scripts/results_200k.sh [train|evaluate|all]
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# an interpreter given in SB3_COOLMAN_PYTHON is used as it is (e.g. with PYTHONPATH on a frozen copy of the code)
if [ -z "${SB3_COOLMAN_PYTHON:-}" ]; then source "$repo_root/scripts/ensure_venv.sh"; fi
RUNS="${RUNS:-$HOME/coolman_runs/200k}"
PY="$SB3_COOLMAN_PYTHON"
common="--env battle-8v8 -n 200000 --num-threads 1 --eval-freq 50000 --eval-episodes 3 --save-freq 50000 --no-progress"
# name|algo|seed|extra arguments
JOBS=(
  "coolman_s0|coolman_ppo|0|"
  "coolman_s1|coolman_ppo|1|"
  "coolman_nodeath_s0|coolman_ppo|0|--env-kwargs death_ends_return:False"
  "coolman_nodeath_s1|coolman_ppo|1|--env-kwargs death_ends_return:False"
  "coolman_fp32_s0|coolman_ppo|0|--hyperparams precision:fp32"
  "coolman_fp32_s1|coolman_ppo|1|--hyperparams precision:fp32"
  "ppo_s0|ppo|0|"
  "dqn_s0|dqn|0|"
  "dgn_s0|dgn|0|"
  "ppo_s1|ppo|1|"
  "dqn_s1|dqn|1|"
  "dgn_s1|dgn|1|"
)

train_one() {
  IFS='|' read -r name algo seed extra <<< "$1"
  folder="$RUNS/$name"
  if [ -f "$folder/done" ]; then echo "[$name] done already"; return 0; fi
  mkdir -p "$folder"
  start=$(date +%s)
  # args.yml is in <run>/battle-8v8/ (RL Zoo's place), or at the top of runs written before
  if [ -f "$folder/$algo/battle-8v8_1/battle-8v8/args.yml" ] || [ -f "$folder/$algo/battle-8v8_1/args.yml" ]; then
    # shellcheck disable=SC2086
    "$PY" "$repo_root/examples/train.py" --resume "$folder/$algo/battle-8v8_1" > "$folder/train.log" 2>&1
  else
    # shellcheck disable=SC2086
    "$PY" "$repo_root/examples/train.py" --algo "$algo" --seed "$seed" -f "$folder" $common $extra > "$folder/train.log" 2>&1
  fi
  echo "$(( $(date +%s) - start ))" > "$folder/wall_seconds"
  touch "$folder/done"
  echo "[$name] trained in $(cat "$folder/wall_seconds") s"
}
export -f train_one
export RUNS PY repo_root common

evaluate_one() {
  IFS='|' read -r name algo seed extra <<< "$1"
  folder="$RUNS/$name"
  out="$folder/evaluation.csv"
  if [ -f "$out" ] || [ ! -f "$folder/done" ]; then return 0; fi
  kwargs=""
  case "$extra" in *death_ends_return*) kwargs="--env-kwargs death_ends_return:False" ;; esac
  # shellcheck disable=SC2086
  "$PY" "$repo_root/examples/evaluate.py" --env battle-8v8 --models "$folder/$algo/battle-8v8_1/battle-8v8.zip" \
    --algos "$algo" --labels "$name" --n-episodes 50 --n-envs 5 --seed 2026 --both-protocols $kwargs --csv "$out" \
    > "$folder/evaluate.log" 2>&1
  echo "[$name] evaluated"
}
export -f evaluate_one

mode="${1:-all}"
if [ "$mode" = train ] || [ "$mode" = all ]; then
  printf '%s\n' "${JOBS[@]}" | OMP_NUM_THREADS=1 xargs -P 2 -I{} bash -c 'train_one "$@"' _ {}
fi
if [ "$mode" = evaluate ] || [ "$mode" = all ]; then
  printf '%s\n' "${JOBS[@]}" | OMP_NUM_THREADS=1 xargs -P 2 -I{} bash -c 'evaluate_one "$@"' _ {}
fi
