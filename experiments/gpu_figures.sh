#!/usr/bin/env bash
# The GPU figures owed by issues 12, 13 and 15, in four parts of under 10 minutes each (one
# lent-device call each), every step bounded by its own timeout so one stall loses one row.
#   bash experiments/gpu_figures.sh a|b|c|d|e|f|g [out_dir]   # SMALL=1: tiny sizes, a CPU check
# a: planning kernels (precision default vs highest, release states 1e5, map batches, EM vs
#    scikit-learn); b: MJX episodes (batch MJX_BATCH, default 1000); c: tossable-workspace
#    labelling of 1e5 points and the fit; d: kinematic episodes vmapped (EPISODES, default
#    512), EM at 2e5 points, MuJoCo C on the GPU host's CPUs (1 and 16 threads); e and f: the
#    scaling curves (issue 15), e the planning kernels and EM, f the episodes, into one
#    scaling_gpu.json (SCALING_JSON: an earlier file of the same card to resume); g: release
#    states through the queue against vmap, and the workspace re-labelled and re-fitted; h: the
#    full shooting training set (2e6 minimum-speed solves) and the decisive labels of 1e5
#    points in one chunk (each restart stage's slowest member paid once, not once a chunk);
#    i: kinematic episodes vmapped (EPISODES, default 4096) with the re-plans in rounds of
#    REPLAN_SLOTS (default 512) against the whole batch, in one process.
# Logs and JSON go to out_dir.
set -u
part=${1:?a, b, c, d, e, f, g, h or i}
out=${2:-${OUT:-gpu_out}}
mkdir -p "$out"
cd "$(dirname "$0")/.."
export PYTHONUNBUFFERED=1
small=${SMALL:-0}
log="$out/$part.log"
step() {
  local t=$1; shift
  echo "=== $(date +%T) [$t s] $*" | tee -a "$log"
  timeout "$t" "$@" 2>&1 | grep --line-buffered -v -E "^\s*$|UserWarning|warnings.warn" | tee -a "$log"
  echo "=== rc ${PIPESTATUS[0]}" | tee -a "$log"
}
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version \
  --format=csv | tee -a "$log"
E=experiments
case "$part$small" in
  a0)
    step 200 python3 $E/bench_precision.py --n-shoot 20000 --repeats 3 --json "$out/precision.json"
    step 170 python3 $E/bench_release.py --n 100000 --single 1 --backends jax --no-paper
    step 45 python3 $E/bench_throwing_map.py --batches 100000,1000000,10000000 --calls 200 \
      --repeats 3 --json "$out/map.json"
    step 120 python3 $E/bench_mixture.py --bic "" --json "$out/em.json" ;;
  a1)
    step 300 python3 $E/bench_precision.py --small --json "$out/precision.json"
    step 120 python3 $E/bench_release.py --n 64 --single 2 --backends jax --no-paper
    step 60 python3 $E/bench_throwing_map.py --batches 1000 --calls 50 --repeats 2 \
      --json "$out/map.json"
    step 200 python3 $E/bench_mixture.py --n 5000 --k 4 --true-k 4 --bic "" --gmr-batch 1000 \
      --json "$out/em.json" ;;
  b0)
    # MJX alone (issue 13 goal 6): its compile (313 s for batch 2 on the dev CPU) and two
    # batches must fit one call.
    step 560 python3 $E/bench_sim.py --mjx-batch ${MJX_BATCH:-1000} --mujoco-episodes 0 \
      --method vmap ;;
  d0)
    # Kinematic episodes vmapped (issue 12 goal 6), EM against scikit-learn at 2e5 points
    # (issue 15), MuJoCo C on this host's CPUs (the baseline of MJX's ratio).
    step 200 python3 $E/bench_episodes.py --episodes ${EPISODES:-512} --methods vmap \
      --no-ticks --cpu-devices 1
    step 120 python3 $E/bench_mixture.py --n 200000 --bic "" --gmr-batch 0 --json "$out/em.json"
    step 200 python3 $E/bench_sim.py --mjx-batch 0 --threads 1,16 --mujoco-episodes 16 ;;
  e0|e1)
    [ -n "${SCALING_JSON:-}" ] && cp "$SCALING_JSON" "$out/scaling_gpu.json"
    extra=""; [ "$small" = 1 ] && extra="--max 100"
    step 560 python3 $E/bench_scaling.py --kernels shooting,map,kinematics,release,em \
      --cap 8 --repeats 2 $extra --json "$out/scaling_gpu.json" ;;
  f0|f1)
    [ -n "${SCALING_JSON:-}" ] && cp "$SCALING_JSON" "$out/scaling_gpu.json"
    max=1000; [ "$small" = 1 ] && max=2
    step 560 python3 $E/bench_scaling.py --kernels episodes --max-episodes $max --cap 40 \
      --repeats 1 --json "$out/scaling_gpu.json" ;;
  g0|g1)
    # Release states through the queue against vmap (issue 15: 1e5 <= 10 s), then the
    # tossable workspace re-labelled with decisive labels (queue solves) and re-fitted.
    n=100000; chunk=25000; [ "$small" = 1 ] && n=48 && chunk=16
    step 370 python3 $E/make_workspace.py n=$n workspace.chunk_size=$chunk method=queue \
      out_dir="$out/ws" copy_figures_to=null copy_model_to=null
    step 190 python3 $E/bench_release.py --n $n --single 0 --backends jax --no-paper \
      --method queue,vmap --cases conveyor ;;
  h0|h1)
    n=100000; shoot="--full --scipy 2 --batch 65536 --chunk 262144"
    [ "$small" = 1 ] && n=48 && shoot="--scipy 1 --batch 64"
    step 150 python3 $E/bench_shooting.py $shoot
    step 420 python3 $E/make_workspace.py n=$n workspace.chunk_size=$n method=queue \
      out_dir="$out/ws" copy_figures_to=null copy_model_to=null ;;
  i0|i1)
    n=${EPISODES:-4096}; [ "$small" = 1 ] && n=2
    step 560 python3 $E/bench_episodes.py --episodes $n --methods vmap --no-ticks \
      --cpu-devices 1 --replan-slots ${REPLAN_SLOTS:-512},0 ;;
  b1)
    step 600 python3 $E/bench_sim.py --mjx-batch 2 --mujoco-episodes 0 --method vmap ;;
  c0)
    step 300 python3 $E/bench_workspace.py --label 100000 --chunk 100000 --calls 50 \
      --queries 1000000 --candidates 40 --fit-n 20000 --json "$out/workspace.json" ;;
  c1)
    step 200 python3 $E/bench_workspace.py --label 64 --chunk 64 --calls 20 --queries 1000 \
      --candidates 4 --fit-n 2000 --json "$out/workspace.json" ;;
  d1)
    step 400 python3 $E/bench_episodes.py --episodes 4 --methods vmap --no-ticks --cpu-devices 1
    step 200 python3 $E/bench_mixture.py --n 5000 --k 4 --true-k 4 --bic "" --gmr-batch 0 \
      --json "$out/em.json"
    step 600 python3 $E/bench_sim.py --mjx-batch 0 --threads 1 --mujoco-episodes 1 ;;
  *) echo "part: a, b, c, d, e, f or g" >&2; exit 2 ;;
esac
