#!/bin/bash
# GPU measurements in short calls (benchmarks/RESULTS.md; issues 18 and 21).
#
# Here, once:   bash benchmarks/gpu_job.sh prepare
#   the Warp wheel in three parts (.whl1-3, the same Warp as the CPU side), the other
#   wheels the GPU machine lacks (.whlx) and the code of 854f8e6 (the baseline before the
#   device-side measurements, .gpujob/old).  All are git-ignored (.git/info/exclude).
# Then three calls of the device tool: carry [".whl1"] `mkdir -p /root/wch && cp .whl1/*
#   /root/wch/`; carry [".whl2"] `cp .whl2/* /root/wch/`; carry [".whl3", ".whlx",
#   ".gpujob"] `cp .whl3/part.* /root/wch/ && W=/root/$(cat .whl3/NAME) && cat
#   /root/wch/part.* > $W && python3 -m pip install -q --no-index --no-deps --target
#   /root/site $W .whlx/*.whl && bash benchmarks/gpu_job.sh run 480 TASK...`
#   (later calls on the warm machine: `bash benchmarks/gpu_job.sh run 480 TASK...`).
#
# Tasks: fig12 | fig10 (examples/jenkins2024/fig12_heap.py at paper, 2 seeds);
#   bench-new-TWIN-N | bench-old-TWIN-N (benchmarks/study.py at tiny, N samples, this
#   tree or 854f8e6); engine-new[-L] (benchmarks/engine.py, with lanes 1 and L);
#   study-TWIN-BATCH[-PRESET[-N]]
#   (demwarp study run jenkins2024 at PRESET, default tiny, its first N samples if given,
#   resumable); profile-TWIN-N[-L] | profbase-TWIN-N (benchmarks/profile_twin.py at tiny,
#   N samples, this tree with L force-kernel lanes (default 1) or the baseline tree put
#   in .gpujob/base by git archive);
#   functions-TWIN-N (profile_twin.py --functions 30: the host functions, under cProfile);
#   kernels-N[-L] (benchmarks/step_kernels.py: a heap batch's step, kernel by kernel,
#   with 1 and L lanes);
#   hidden-CASE (benchmarks/hidden_mechanisms.py with the heap at small and the drum at
#   tiny-long, --suggest --follow, resumable from its cache); mcc-SERIES-PRESET (demwarp
#   diagnose of examples/mcc, mu_r and CED free, the highest speed held out: 45 rpm, 60
#   for coexsist; resumable).  Tasks joined by
#   commas ("A,B") run at the same time on the one card.
#   Each group runs in what is left of the budget [s].  Everything is written under
#   /root/runs and packed into $OUT/runs.tgz after each group (so a call cut short still
#   brings back what finished); put it in .gpuout/ to carry it into the next machine,
#   where it is unpacked first.
set -u
if [ "${1:-}" = prepare ]; then
  set -e
  bash ../shared/tools/prepare-warp-wheel.sh "$(python3 -c 'import warp; print(warp.__version__)' 2>/dev/null || echo 1.20.1)"
  mkdir -p .whlx .gpujob/old
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --platform manylinux_2_28_x86_64 -d .whlx netCDF4 cftime SALib multiprocess dill \
    pyDOE3 tomli-w meshio
  git archive 854f8e6 demwarp twins studies benchmarks | tar -x -C .gpujob/old
  for p in /.whl1/ /.whl2/ /.whl3/ /.whlx/ /.gpujob/ /.gpuout/ /runs/; do
    grep -qxF "$p" .git/info/exclude || echo "$p" >> .git/info/exclude
  done
  du -sh .whl1 .whl2 .whl3 .whlx .gpujob
  exit 0
fi
[ "${1:-}" = run ] || { echo "usage: gpu_job.sh prepare | run BUDGET_S TASK..." >&2; exit 2; }
shift
START=$(date +%s); BUDGET=$1; shift
export PYTHONPATH=/root/site:$PWD WARP_CACHE_PATH=/root/wcache PYTHONUNBUFFERED=1
mkdir -p /root/runs/logs
if [ -f .gpuout/runs.tgz ] && [ ! -f /root/runs/.restored ]; then
  tar -xzf .gpuout/runs.tgz -C /root && touch /root/runs/.restored
fi
nvidia-smi --query-gpu=name,driver_version,memory.total,utilization.gpu --format=csv | tee -a /root/runs/logs/card.txt
python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__)" 2>&1 | tail -1
task() {  # task T LEFT: one task, its log in /root/runs/logs/T.log
  local T=$1 LEFT=$2 L=/root/runs/logs/$1.log TW B P N
  case $T in
    fig12|fig10) timeout $LEFT python3 examples/jenkins2024/fig12_heap.py --figure ${T#fig} \
        --preset paper --device cuda --seeds 0 1 --out /root/runs/$T-paper.csv > $L 2>&1 ;;
    bench-new-*) IFS=- read -r _ _ TW N <<< "$T"
      timeout $LEFT python3 benchmarks/study.py --device cuda --preset tiny --samples $N \
        --twins $TW --json > $L 2>&1 ;;
    bench-old-*) IFS=- read -r _ _ TW N <<< "$T"
      (cd .gpujob/old && PYTHONPATH=/root/site:$PWD WARP_CACHE_PATH=/root/wcache-old \
        timeout $LEFT python3 benchmarks/study.py --device cuda --preset tiny --samples $N \
        --twins $TW --json) > $L 2>&1 ;;
    engine-new*) IFS=- read -r _ _ LN <<< "$T"
      timeout $LEFT python3 benchmarks/engine.py --device cuda --json \
        --lanes 1${LN:+,$LN} > $L 2>&1 ;;
    profile-*) IFS=- read -r _ TW N LN <<< "$T"
      timeout $LEFT python3 benchmarks/profile_twin.py --device cuda --preset tiny \
        --samples $N --twins $TW --lanes ${LN:-1} > $L 2>&1 ;;
    kernels-*) IFS=- read -r _ N LN <<< "$T"
      timeout $LEFT python3 benchmarks/step_kernels.py --device cuda --preset tiny \
        --samples $N --lanes 1${LN:+,$LN} > $L 2>&1 ;;
    functions-*) IFS=- read -r _ TW N <<< "$T"
      timeout $LEFT python3 benchmarks/profile_twin.py --device cuda --preset tiny \
        --samples $N --twins $TW --functions 30 > $L 2>&1 ;;
    profbase-*) IFS=- read -r _ TW N <<< "$T"
      (cd .gpujob/base && PYTHONPATH=/root/site:$PWD \
        timeout $LEFT python3 benchmarks/profile_twin.py --device cuda --preset tiny \
        --samples $N --twins $TW) > $L 2>&1 ;;
    hidden-*) timeout $LEFT python3 benchmarks/hidden_mechanisms.py --case ${T#hidden-} \
        --device cuda --preset heap=small,drum=tiny-long --suggest --follow \
        --out /root/runs/hidden-small > $L 2>&1 ;;
    mcc-*) IFS=- read -r _ S P <<< "$T"; H=45; [ "$S" = coexsist ] && H=60
      timeout $LEFT python3 -m studies.cli diagnose examples/mcc/mcc_drum.toml --twin drum \
        --series $S --preset $P --free mu_r ced --holdout rpm=$H --device cuda \
        --out /root/runs/mcc-$S-$P > $L 2>&1 ;;
    study-*) IFS=- read -r _ TW B P N <<< "$T"; P=${P:-tiny}
      timeout $LEFT python3 -m studies.cli study run jenkins2024 --twin $TW --preset $P \
        --device cuda --batch-size $B ${N:+--limit $N} --out /root/runs/$TW-$P \
        --no-progress > $L 2>&1 ;;
    *) echo "unknown task $T" > $L; false ;;
  esac
  echo "rc $? $T $(date -u +%T)"; tail -25 $L
}
for G in "$@"; do  # a group "A,B" runs its tasks at the same time (the card is shared)
  LEFT=$((BUDGET - ($(date +%s) - START)))
  if [ $LEFT -lt 30 ]; then echo "SKIP $G (left $LEFT s)"; continue; fi
  echo "=== $G (left $LEFT s) $(date -u +%T)"
  for T in ${G//,/ }; do task $T $LEFT > /root/runs/logs/$T.summary 2>&1 & done
  wait
  for T in ${G//,/ }; do cat /root/runs/logs/$T.summary; done
  mkdir -p "$OUT" && tar -czf "$OUT/runs.tgz" -C /root --exclude=runs/.restored runs
done
ls -la "$OUT"
