#!/usr/bin/env bash
# The GPU measurements the README table and the open issues still need, as named stages
# run one after another inside one time budget (each stage gets what is left, so a call
# cut short still returns every file written so far). Benchmark JSON goes to OUT/bench
# (`reboot perf-table --import OUT/bench --write README.md` files it under
# analysis/benchmarks/ afterwards), training runs' rows to OUT/runs/NAME.
#
#   bash analysis/benchmarks/gpu_suite.sh OUT BUDGET_S STAGE [STAGE ...]
#
# Stages:
#   render64     physics + both 64x64 cameras at 4,096 envs, default search (the H100 target)
#   render-ab    physics + both 64x64 cameras at 4,096 envs, nearest-hit search reduce vs loop
#   render128    the same at 128x128, 4,096 and 1,024 envs, with the faster search of render-ab
#   memory       pixel agent with 200K + 60K buffers at 1 and 8 seeds: a training-like donated
#                program's XLA account and the allocator peak (bytes, how many fit); run
#                with the allocator's pool preallocated (on-demand growth left a 4.9 GiB-
#                buffer heap too fragmented for the 8-seed scratch on an H100, 2026-12-15)
#   loop-memory  XLA's account of the real training iteration (pixels 64x64 + VICE, 200K + 60K
#                buffers) at 1 and 8 seeds, updates one seed at a time, from shapes: how many
#                seeds fit (the CPU's account, 2026-12-17: 8 fit with 40 GiB)
#   encoder-ab   pixel update at 8 seeds: conv lax | gemm x float32 | bfloat16
#   strides      pixel update at 8 seeds, conv strides 2,2,1,1 | 2,2,2,2 (2,1,1,1 and
#                1 seed: session 13, H200)
#   mobilenet    pixel update with MobileNetV3-Small (the paper's encoder; 119 GFLOP a
#                seed-update against the conv's 474) at 1 and 8 seeds, and 8 one at a time
#   profile      device time by code scope: pixel update at 1 and 8 seeds, state at 32; XLA
#                command buffers off, or their kernels are one unattributed event each
#   seed-groups  pixel update at 8 seeds: all vmapped | groups of 1 | 4 run in turn
#   ensemble-ab  state update at 32 seeds: critic ensemble input shared | broadcast (alike
#                on the CPU; entries record layout_copy_bytes_per_update)
#   state-split  state update at 32 seeds with the time split
#   resets-pixels BC pick-up resets from both cameras at 32x32 (demos, both policies,
#                100 starts an object); 4 x 10K BC steps of 12.5 GFLOP: hours on a 2-core CPU
#   loop         the training iteration's env steps/s: state + ground truth at 8 seeds, 8
#                envs a seed, ended envs idle | reset at once (run.auto_reset); 1 | 8 envs:
#                2026-12-17 (30.4 | 99.7 env steps/s a seed, H100)
#   loop-pixels  the same for pixels 32x32 + VICE at 4 seeds, updates one seed at a time,
#                1 | 4 envs a seed
#   gt-curves    ground-truth state RLPD (UTD 4, 8 seeds, 8 envs a seed: the same updates per
#                transition; run.auto_reset; 200K env steps a seed, 64 evaluation episodes
#                every 8K) on valve_pose_a and reposition_valve, cut off by
#                the cap (at 99.7 env steps/s a seed without auto-reset, bench loop on an H100
#                2026-12-17, ~20K of the 200K steps a call; run the stage again on the warm
#                machine to resume);
#                GT_TASKS=valve_pose_a runs one; GT_SET="agent.init_temperature=0.1" adds
#                overrides (its own run directory, named after them);
#                GT_CAP=470 gives each run that many seconds (default 280);
#                GT_LANES="agent.init_temperature=1.0,0.1" runs those configs as lanes of
#                the same program (`train --lanes`: an A/B in one compile; at 8 x 8 envs a
#                lane the update is far from filling an H100, so each arm should lose
#                little speed: not yet measured)
#   gt-ab        gt-curves for each finger action mode in turn, delta then absolute
#                (env.action_mode: an env setting, so two programs, not lanes; one after the
#                other, since processes on one card time-slice: 2026-12-13), each run given
#                GT_CAP seconds; GT_* as for gt-curves (GT_TASKS=valve_pose_a, GT_CAP,
#                GT_LANES). Run it again on the warm machine to resume both
#   sac          Brax SAC vs our RLPD at UTD 1 and 4, same env and budget
#   peer         issue 34: our RLPD (UTD 1, then 4) vs Brax SAC on MuJoCo Playground's
#                CartpoleSwingup, 100K env steps, 3 seeds, evaluations every 10K; target a
#                return >= 750 by 100K. Needs the optional extra on the device: run
#                device-wheels.sh with `playground==0.2.0 lxml==6.2.1 tqdm==4.70.2` (warp-lang
#                is not needed: MJX's JAX backend); without it the stage's one line says so.
#                Learners run in the order rlpd_utd1, brax_sac, rlpd_utd4, the file saved
#                after each; PEER_LEARNERS="rlpd_utd4" runs the rest in a later call
#   vice         pixel VICE at 32x32: valve_pose_a from scratch, then valve_pose_b with its
#                buffers as prior data plus from-scratch lanes in the same program; agent
#                updates one seed at a time (run.seed_batch=1), 4 envs a seed, auto-reset;
#                6K env steps a seed each, so both fit one call (pose B needs pose A done)
set -u
OUT=${1:?OUT dir}; BUDGET=${2:?budget in seconds}; shift 2
STAGES="render64 render-ab render128 memory loop-memory encoder-ab strides mobilenet profile seed-groups ensemble-ab state-split resets-pixels loop loop-pixels gt-curves gt-ab sac peer vice"
for stage in "$@"; do  # every name is checked before anything runs
  case " $STAGES " in *" $stage "*) ;; *)
    echo "gpu_suite.sh: stage=$stage; allowed: ${STAGES// /, }" >&2; exit 2 ;; esac
done
B=$OUT/bench; mkdir -p "$B" "$OUT/runs"
# compiled programs persist on the machine between calls while it stays warm: a run resumed
# in the next call, or a benchmark repeated, compiles nothing again (only `first_seconds`
# of the timings changes)
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/gpu_suite_jax_cache}
T0=$(date +%s)
# `rb` must be a program (timeout runs it), not a shell function
RBIN=/tmp/gpu_suite_bin; mkdir -p "$RBIN"; export PATH="$RBIN:$PATH"
if command -v reboot >/dev/null; then ln -sf "$(command -v reboot)" "$RBIN/rb"
else printf '#!/bin/sh\nexec python3 -c "import sys; from harness.cli import main; sys.exit(main())" "$@"\n' \
  > "$RBIN/rb"; chmod +x "$RBIN/rb"; fi
left() { echo $(( BUDGET - ($(date +%s) - T0) )); }
# step CAP CMD...: run CMD for at most min(CAP, what is left) seconds; skip when < 20 s left
step() {
  local cap=$1 lim; shift; lim=$(left); [ "$cap" -lt "$lim" ] && lim=$cap
  if [ "$lim" -lt 20 ]; then echo "=== skipped (budget): $*"; return; fi
  echo "=== [$(( $(date +%s) - T0 ))s] $* (limit ${lim}s)"
  timeout -k 5 "$lim" "$@"; echo "=== rc=$?"
}
faster_search() {  # the render_method with the higher 64x64 env_steps_per_s in OUT's files
  python3 - "$B" <<'PY'
import glob, json, sys
rate = {}
for f in glob.glob(sys.argv[1] + "/render-*.json"):
    d = json.load(open(f))
    for e in (e for e in d["entries"] if e["image_size"] == 64):
        rate[(d.get("overrides") or {}).get("render_method")
             or d.get("config", {}).get("render_method", "reduce")] = e["env_steps_per_s"]
print(max(rate, key=rate.get) if rate else "loop")
PY
}
train_run() {  # NAME CAP ARGS... : a `reboot train` whose rows, config and value check come back
  local name=$1 cap=$2; shift 2; local d=/tmp/gpu_suite_runs/$name
  mkdir -p "$OUT/runs/$name"
  step "$cap" rb train --out "$d" "$@" > "$OUT/runs/$name/log.txt" 2>&1
  tr '\r' '\n' < "$OUT/runs/$name/log.txt" | grep -v '^WARNING' | tail -3
  cp "$d/results.jsonl" "$d/config.yaml" "$OUT/runs/$name/" 2>/dev/null
  # the critics' Q against their policy's soft returns, from the newest checkpoint
  step 90 rb value-check "$d" --episodes 32 2>&1 | grep -v '^WARNING' | tail -12
  cp "$d/value_check.json" "$OUT/runs/$name/" 2>/dev/null
}
GT="run.pixels=false run.reward=ground_truth env.privileged=true"
VICE="run.image_size=32 run.total_env_steps=6000 run.eval_every=1500 run.eval_episodes=16
      run.seed_batch=1 run.envs_per_seed=4 run.auto_reset=true"

for stage in "$@"; do
  case $stage in
    render64)
      step 110 rb bench render --sizes 4096 --image-sizes 64 --steps 25 --out "$B" ;;
    render-ab)
      step 110 rb bench render --sizes 4096 --image-sizes 64 --steps 25 --out "$B" \
        --set render_method=reduce
      step 110 rb bench render --sizes 4096 --image-sizes 64 --steps 25 --out "$B" \
        --set render_method=loop ;;
    render128)
      step 150 rb bench render --sizes 4096 1024 --image-sizes 128 --steps 25 --out "$B" \
        --set render_method="$(faster_search)" ;;
    memory)
      XLA_PYTHON_CLIENT_PREALLOCATE=true \
        step 120 rb bench update --kinds --memory-seeds 1 8 --out "$B" ;;
    loop-memory)
      step 240 rb bench loop --memory --pixels --image-sizes 64 --seeds 1 8 --seed-batch 1 \
        --out "$B" ;;
    encoder-ab)
      step 200 rb bench update --kinds pixels --seeds 8 --memory-seeds --conv lax gemm \
        --encoder-dtype float32 bfloat16 --no-split --out "$B" ;;
    strides)
      step 160 rb bench update --kinds pixels --seeds 8 --memory-seeds \
        --encoder-strides 2,2,1,1 2,2,2,2 --no-split --steps 20 --out "$B" ;;
    mobilenet)
      step 240 rb bench update --kinds pixels --seeds 1 8 --memory-seeds --no-split \
        --encoder mobilenet --seed-batch 1 --steps 20 --out "$B" ;;
    profile)
      XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=" \
        step 200 rb bench update --kinds pixels --seeds 1 8 --memory-seeds --no-split \
        --profile --steps 20 --out "$B"
      XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=" \
        step 90 rb bench update --kinds state --seeds 32 --memory-seeds --no-split \
        --profile --out "$B" ;;
    seed-groups)
      step 260 rb bench update --kinds pixels --seeds 8 --memory-seeds --no-split \
        --seed-batch 1 4 --steps 20 --out "$B" ;;
    ensemble-ab)
      step 120 rb bench update --kinds state --seeds 32 --memory-seeds --no-split \
        --ensemble-input shared broadcast --out "$B" ;;
    state-split)
      step 100 rb bench update --kinds state --seeds 32 --memory-seeds --out "$B" ;;
    resets-pixels)
      step 300 rb bench resets --pixels --image-sizes 32 --starts 100 --out "$B" ;;
    loop)
      step 150 rb bench loop --seeds 8 --envs-per-seed 8 --auto-reset off on --steps 2 \
        --out "$B" ;;
    loop-pixels)
      step 300 rb bench loop --pixels --image-sizes 32 --seeds 4 --seed-batch 1 \
        --envs-per-seed 1 4 --steps 2 --out "$B" ;;
    gt-curves)
      for t in ${GT_TASKS:-valve_pose_a reposition_valve}; do
        extra="${GT_SET:-}${GT_LANES:+ lanes $GT_LANES}"
        train_run "gt_$t${extra:+_$(printf %s "$extra" | tr -c 'A-Za-z0-9.' _)}" \
          "${GT_CAP:-280}" --task "$t" --preset small --seeds 8 \
          --set $GT run.envs_per_seed=8 run.auto_reset=true run.total_env_steps=200000 \
          run.eval_every=8000 run.eval_episodes=64 ${GT_SET:-} ${GT_LANES:+--lanes $GT_LANES}
      done ;;
    gt-ab)
      for mode in delta absolute; do
        GT_SET="env.action_mode=$mode${GT_SET:+ $GT_SET}" bash "$0" "$OUT" "$(left)" gt-curves
      done ;;
    sac)
      step 450 rb bench sac --steps 20000 --eval-every 2000 --seeds 2 --out "$B" ;;
    peer)
      step 500 rb bench peer --steps 100000 --eval-every 10000 --seeds 3 \
        --learners ${PEER_LEARNERS:-rlpd_utd1 brax_sac rlpd_utd4} --out "$B" ;;
    vice)
      train_run vice_pose_a 290 --task valve_pose_a --preset small --seeds 4 --set $VICE
      train_run vice_pose_b 290 --task valve_pose_b --preset small --seeds 4 \
        --prior /tmp/gpu_suite_runs/vice_pose_a --init-transitions 20000 \
        --set $VICE run.scratch_seeds=4 ;;
  esac
done
ls -la "$B" "$OUT"/runs/* 2>/dev/null
