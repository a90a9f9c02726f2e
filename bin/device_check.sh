#!/usr/bin/env bash
# bin/device_check.sh: everything this project measures on an accelerator, in one short run.
#
# Prints the device, runs the SMPL kernel's tests and the train-step tests on it, then the JAX
# side of bin/bench_smpl.py, bin/bench_train.py at paper size (float32 and bf16, batch 64),
# bin/bench_eval.py (K = 1 and 10), and 300 steps of configs/synthetic_paper.yaml (`egohmr synth`
# + `egohmr train`), and writes docs/benchmarks_gpu.md (throughput, peak device memory, compile
# times; bin/device_report.py assembles it from each part's JSON). Each part has a time budget
# (`timeout`); the whole run, installation included, stops within DEVICE_CHECK_BUDGET_S (default
# 480 s = 8 minutes): a part that would not fit, or runs past its budget, is skipped with a
# message in the report instead. Without an accelerator it exits with status 3 and the message
# "no accelerator" before running anything else.
#
#   bash bin/device_check.sh                     # JAX with a GPU already installed
#
# Installing, where pip reaches the registry (the README's GPU line: CUDA 12 wheels, which
# need an NVIDIA driver for CUDA 12; jax[cuda13]==0.10.2 is the same for a CUDA 13 driver):
#
#   DEVICE_CHECK_INSTALL=online bash bin/device_check.sh
#       # runs: pip install -e ".[test]" "jax[cuda12]==0.10.2"
#
# Installing offline, on a machine that already has a CUDA build of jax, flax, optax and orbax:
# prepare the project's other dependencies as wheels for THAT machine's Python beforehand, on
# any machine with the registry (same OS and CPU architecture; pick the Python version):
#
#   pip download -d wheels --only-binary=:all: --python-version 3.11 \
#       --platform manylinux2014_x86_64 --platform manylinux_2_28_x86_64 \
#       opencv-python-headless trimesh pyyaml tqdm grain scipy matplotlib safetensors joblib \
#       tensorboardX numpy pytest ruff "setuptools>=77"
#
# copy wheels/ over, then
#
#   DEVICE_CHECK_WHEELS=/path/to/wheels bash bin/device_check.sh
#       # runs: pip install --no-index --find-links WHEELS --no-build-isolation -e ".[test]"
#       # (jax, flax, optax and orbax are already satisfied, so pip keeps the CUDA builds)
#
# Running without installing the project, on an image that already has jax with its CUDA
# plugin, flax, optax, orbax-checkpoint, numpy, opencv-python-headless, scipy, matplotlib,
# pyyaml, tqdm, safetensors, joblib and pytest (a CUDA 13 image with Python 3.12 and jax 0.11,
# say): bring the five missing packages, and smplx for the parity tests where torch is there,
# as wheels for that Python (12 MB), prepared where pip reaches the registry:
#
#   pip download -d wheels --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#       --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 \
#       grain==0.2.19 array-record==0.10.0 portpicker trimesh tensorboardX smplx
#
# then, on the accelerator machine, in the checkout's root (the configs resolve from configs/):
#
#   pip install -q --no-index --no-deps --target /tmp/site wheels/*.whl
#   PYTHONPATH=/tmp/site:$PWD PYTHON=python3 bash bin/device_check.sh
#
# Other settings: PYTHON (default python), DEVICE_CHECK_OUT (default docs/benchmarks_gpu.md),
# DEVICE_CHECK_WORK (scratch folder; default a new temporary one, kept and printed at the end),
# DEVICE_CHECK_ALLOW_CPU=1 (tests/test_device_check.py only: run the parts' orchestration on the
# CPU, with a budget so small that every part is skipped).
set -u -o pipefail

START=$SECONDS
BUDGET=${DEVICE_CHECK_BUDGET_S:-480}
PY=${PYTHON:-python}
cd "$(dirname "$0")/.."
OUT=${DEVICE_CHECK_OUT:-docs/benchmarks_gpu.md}
if [[ -n "${DEVICE_CHECK_WORK:-}" ]]; then
    WORK=$DEVICE_CHECK_WORK
else
    WORK=$(mktemp -d "${TMPDIR:-/tmp}/device_check.XXXXXX")
    trap 'rm -rf "$WORK"' EXIT   # kept (and printed) once something was measured; see the end
fi
PARTS="$WORK/parts"
mkdir -p "$PARTS"
REPORT="$PY bin/device_report.py"
RESERVE=15   # seconds kept for writing the report

left() { echo $(( BUDGET - (SECONDS - START) - RESERVE )); }

record() {  # record PART STATUS REASON [extra device_report record args...]
    local part=$1 status=$2 reason=$3
    shift 3
    $REPORT record --out "$PARTS/$part.json" --part "$part" --status "$status" --reason "$reason" "$@" \
        || echo "device_check: could not record part $part" >&2
}

# run_part PART BUDGET_S MIN_S COMMAND...: run COMMAND with at most BUDGET_S seconds (less when the
# run's budget is nearly spent), skip it when fewer than MIN_S seconds are left. Its output goes
# to the terminal and to WORK/PART.log.
run_part() {
    local part=$1 budget=$2 min=$3
    shift 3
    local avail
    avail=$(left)
    if (( avail < min )); then
        echo "device_check: SKIP $part: ${avail} s left of the ${BUDGET} s budget, it needs at least ${min} s" >&2
        record "$part" skipped "not started: ${avail} s left of the run's ${BUDGET} s budget, needs ${min} s"
        return 1
    fi
    (( budget > avail )) && budget=$avail
    echo "device_check: == $part (at most ${budget} s)" >&2
    local t0=$SECONDS rc=0
    timeout -k 10 "$budget" "$@" 2>&1 | tee "$WORK/$part.log" || rc=$?
    local took=$(( SECONDS - t0 ))
    if (( rc == 124 || rc == 137 )); then
        echo "device_check: SKIP $part: ran past its ${budget} s budget (stopped)" >&2
        record "$part" skipped "stopped after its ${budget} s budget" --wall-s "$took"
        return 1
    elif (( rc != 0 )); then
        echo "device_check: FAIL $part (exit $rc), log: $WORK/$part.log" >&2
        if [[ ! -s "$PARTS/$part.json" ]] || ! grep -q '"status": "ok"' "$PARTS/$part.json"; then
            record "$part" failed "exit status $rc (log: $WORK/$part.log): $(tail -n 1 "$WORK/$part.log" | cut -c1-160)" \
                --wall-s "$took"
        fi
        return 1
    fi
    return 0
}

# ---------------------------------------------------------------- installation (optional)
if [[ -n "${DEVICE_CHECK_INSTALL:-}" && "${DEVICE_CHECK_INSTALL}" != online ]]; then
    echo "device_check: DEVICE_CHECK_INSTALL must be 'online' (or unset); got '${DEVICE_CHECK_INSTALL}'" >&2
    exit 2
fi
if [[ "${DEVICE_CHECK_INSTALL:-}" == online ]]; then
    timeout -k 10 "$(left)" $PY -m pip install -q -e ".[test]" "jax[cuda12]==0.10.2" \
        || { echo "device_check: pip install failed or ran out of time" >&2; exit 2; }
elif [[ -n "${DEVICE_CHECK_WHEELS:-}" ]]; then
    [[ -d "$DEVICE_CHECK_WHEELS" ]] || { echo "device_check: DEVICE_CHECK_WHEELS=$DEVICE_CHECK_WHEELS is not a folder" >&2; exit 2; }
    timeout -k 10 "$(left)" $PY -m pip install -q --no-index --find-links "$DEVICE_CHECK_WHEELS" \
        --no-build-isolation -e ".[test]" \
        || { echo "device_check: offline pip install from $DEVICE_CHECK_WHEELS failed" >&2; exit 2; }
fi

# ---------------------------------------------------------------- the device (fail loudly)
# The backend JAX picks by itself: "cpu" means no accelerator (exit 3 with the message).
rc=0
timeout -k 5 90 $PY bin/device_report.py preflight --out "$PARTS/device.json" \
    ${DEVICE_CHECK_ALLOW_CPU:+--allow-cpu} || rc=$?
if (( rc != 0 )); then
    (( rc == 124 || rc == 137 )) && echo "device_check: no accelerator: JAX did not initialise within 90 s" >&2
    echo "device_check: no accelerator usable by JAX; nothing was measured" >&2
    exit 3
fi
PLATFORM=$($PY -c "import json,sys; print(json.load(open(sys.argv[1]))['jax_platforms'])" "$PARTS/device.json")
export JAX_PLATFORMS=$PLATFORM   # every later part must run on it, never fall back to the CPU
trap - EXIT
command -v nvidia-smi >/dev/null && nvidia-smi -L

# ---------------------------------------------------------------- tests on the device
pytest_part() {  # pytest_part PART BUDGET PATHS...: record the pytest summary line with the status
    local part=$1 budget=$2
    shift 2
    local t0=$SECONDS
    if run_part "$part" "$budget" 30 $PY -m pytest -q -x -p no:cacheprovider "$@"; then
        record "$part" ok "" --wall-s $(( SECONDS - t0 )) --command-line "pytest $*" --summary-from "$WORK/$part.log"
    elif grep -q '"status": "failed"' "$PARTS/$part.json" 2>/dev/null; then  # failed, not skipped
        record "$part" failed "pytest failed (log: $WORK/$part.log)" --wall-s $(( SECONDS - t0 )) \
            --command-line "pytest $*" --summary-from "$WORK/$part.log"
    fi
}
pytest_part pytest_smpl 60 tests/smpl
pytest_part pytest_train 90 tests/test_train.py tests/test_mixed_precision.py

# ---------------------------------------------------------------- benchmarks
# bench_train's worker takes the precision as --precision (train.compute_dtype); older copies as --bf16.
if grep -q -- '"--precision"' bin/bench_train.py; then
    F32_FLAGS="--precision float32" BF16_FLAGS="--precision bfloat16"
else
    F32_FLAGS="" BF16_FLAGS="--bf16"
fi
run_part smpl 45 25 $REPORT bench --part smpl --out "$PARTS/smpl.json" bin/bench_smpl.py -- --worker ours
run_part train_float32 75 40 $REPORT bench --part train_float32 --out "$PARTS/train_float32.json" bin/bench_train.py \
    -- --worker jax --size paper --batch 64 --steps 5 --warmup 1 $F32_FLAGS
run_part train_bf16 75 40 $REPORT bench --part train_bf16 --out "$PARTS/train_bf16.json" bin/bench_train.py \
    -- --worker jax --size paper --batch 64 --steps 5 --warmup 1 $BF16_FLAGS
run_part eval 60 30 $REPORT bench --part eval --out "$PARTS/eval.json" bin/bench_eval.py \
    -- --worker jax --size paper --batch 8 --steps 3 --warmup 1 --samples 1 10

# ---------------------------------------------------------------- 300 steps of synthetic_paper
# 640 rendered training frames (10 batches of 64, reused every epoch): the run measures the step
# and the input pipeline, not what the network learns.
DATA="$WORK/synthetic_paper"
RUN="$WORK/run_synthetic_paper"
WORKERS=$(( $(nproc) > 2 ? $(nproc) - 2 : 1 ))
if run_part synth 40 15 $REPORT cli --part synth --out "$PARTS/synth.json" -- \
        synth --config synthetic_paper --out "$DATA" --frames 640 --quiet; then
    if run_part train_run 100 45 $REPORT cli --part train_run --out "$PARTS/train_run.json" -- \
            train --config synthetic_paper --workdir "$RUN" --quiet \
            --set data.root="$DATA" --set train.num_steps=300 --set train.log_every=50 \
            --set train.val_every=0 --set train.checkpoint_every=300 --set data.worker_count="$WORKERS"; then
        $REPORT train-run "$RUN" --out "$PARTS/synthetic_paper.json" --cli-json "$PARTS/train_run.json" \
            || record synthetic_paper failed "could not read $RUN/metrics.jsonl"
    fi
fi

# ---------------------------------------------------------------- the report
$REPORT assemble "$PARTS" --out "$OUT"
rc=$?
echo "device_check: $(( SECONDS - START )) s in all; report $OUT; parts and logs in $WORK" >&2
exit $rc
