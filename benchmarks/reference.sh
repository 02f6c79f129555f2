#!/usr/bin/env bash
# The reference comparisons that docs/benchmarks.md quotes (benchmarks/reference/*.json), made with `sb3-course compare`.
# One budget per env for all algorithms; the seeds reported (10...) are not the seeds the shipped hyperparameters
# were tuned on (0-4 for REINFORCE on CartPole, 0-9 on Acrobot (reported on 40-49 in docs/benchmarks.md), 0-5 and 20-29 for FQI on CartPole (reported on 20-29, then 30-39), 0 for FQI's Acrobot first guess, 0-2 for the tabular methods; the zoo's own entries for A2C / PPO / DQN / QR-DQN).
# About an hour and a half of 2 cores. Resumable: run it again and the finished runs are reused.
#   bash benchmarks/reference.sh [NAME ...]       # default: all of them
set -euo pipefail
cd "$(dirname "$0")/.."
SB3_COURSE=${SB3_COURSE:-.venv/bin/sb3-course}
OUT=${OUT:-logs/reference}
JOBS=${JOBS:-2}

run() {
    local name=$1
    shift
    "$SB3_COURSE" compare "$@" --jobs "$JOBS" --out "$OUT/$name" || echo "compare $name: exit $?"
    cp "$OUT/$name/compare.json" "benchmarks/reference/$name.json"
    cp "$OUT/$name/compare.md" "benchmarks/reference/$name.md"
    cp "$OUT/$name/curves.png" "benchmarks/reference/$name-curves.png"
    cp "$OUT/$name/profile.png" "benchmarks/reference/$name-profile.png"
}

mkdir -p benchmarks/reference
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(cartpole_pg cartpole_value cartpole_report cartpole_report2 acrobot_pg acrobot_value frozenlake_tabular cliffwalking_tabular)
for name in "${names[@]}"; do
    case $name in
    cartpole_pg) run "$name" --envs CartPole-v1 --algos reinforce a2c ppo --seed-list 10 11 12 13 14 15 16 17 18 19 \
        -n 50000 --eval-freq 5000 --eval-episodes 10 ;;
    cartpole_value) run "$name" --envs CartPole-v1 --algos fqi dqn qrdqn --seed-list 10 11 12 13 14 15 16 17 18 19 \
        -n 50000 --eval-freq 5000 --eval-episodes 10 ;;
    cartpole_report) run "$name" --envs CartPole-v1 --algos fqi --seed-list 20 21 22 23 24 25 26 27 28 29 \
        -n 50000 --eval-freq 2500 --eval-episodes 10 -params n_iterations:10 gradient_steps:100 \
        "policy_kwargs:dict(net_arch=[64, 64], n_critics=2)" ;;  # FQI's first entry of 2026-12-20 (since replaced), on seeds fixed before it was run
    cartpole_report2) run "$name" --envs CartPole-v1 --algos fqi --seed-list 30 31 32 33 34 35 36 37 38 39 \
        -n 50000 --eval-freq 2500 --eval-episodes 10 ;;  # FQI's shipped entry (n_critics=3, K=20, S=50), on seeds fixed before it was run
    acrobot_pg) run "$name" --envs Acrobot-v1 --algos reinforce a2c ppo --seed-list 10 11 12 13 14 \
        -n 100000 --eval-freq 10000 --eval-episodes 10 ;;
    acrobot_value) run "$name" --envs Acrobot-v1 --algos fqi dqn qrdqn --seed-list 10 11 12 13 14 \
        -n 100000 --eval-freq 10000 --eval-episodes 10 ;;
    frozenlake_tabular) run "$name" --envs FrozenLake-v1 --algos qlearning sarsa expected_sarsa \
        --seed-list 10 11 12 13 14 15 16 17 18 19 -n 200000 --eval-freq 20000 --eval-episodes 100 ;;
    cliffwalking_tabular) run "$name" --envs CliffWalking-v1 --algos qlearning sarsa expected_sarsa \
        --seed-list 10 11 12 13 14 15 16 17 18 19 -n 100000 --eval-freq 10000 --eval-episodes 10 \
        --threshold CliffWalking-v1=-13 --env-kwargs max_episode_steps:100 ;;  # (no time limit of its own: a greedy
        # policy that walks in circles would never end an evaluation episode)
    *) echo "unknown reference $name" >&2; exit 2 ;;
    esac
done
