#!/usr/bin/env bash
# Retrains everything we ship from scratch (`make retrain`): the synthetic train/val/test logs,
# the 2D backbone, the feature cache, the decoder runs (five variants and two overfitting runs) and
# the single-camera baseline, then ships the checkpoints into sample_logs/checkpoints and rewrites
# docs/results.md.
# Every stage resumes: finished logs are kept, training runs continue from runs/*/last.
# On 2 cores: data about 15 min, backbone about 70 min, cache 5 min, decoders and the baseline
# about 4 h 50 min (eight epochs a variant, 60 rays, and the two depth-guided runs; docs/detector.md),
# the data-scale runs and the sparing epoch of nine runs about 1 h: about 7 h in all.
#
# RETRAIN_SCALE=smoke runs the same chain at a toy size (two training worlds of 4 frames, one
# epoch of at most 8 frames a run) to check it end to end in minutes. It writes where the full
# run does, so run it in a copy of the repository: `make retrain-smoke` does.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
P=.venv/bin/priorlens

case ${RETRAIN_SCALE:-full} in
    full) FRAMES=40 TRAIN_LOGS=40 VAL_LOGS=6 TEST_LOGS=8 BACKBONE=(--epochs 5) RUN=() EVAL=() ;;
    smoke) FRAMES=4 TRAIN_LOGS=2 VAL_LOGS=1 TEST_LOGS=1 BACKBONE=(--epochs 1 --max-frames 8 --val-frames 4)
        RUN=(--epochs 1 --max-frames 8) EVAL=(--logs data/test/test-000000) ;;
    *) echo "retrain: RETRAIN_SCALE: expected full or smoke, got ${RETRAIN_SCALE}" >&2; exit 2 ;;
esac

mkdir -p runs
stage() {  # what starts now, into runs/retrain-stages.log (the stage times docs/detector.md gives)
    echo "$(date -u +%FT%TZ) ${RETRAIN_SCALE:-full} $*" >> runs/retrain-stages.log
}

synth() {  # preset, number of logs
    local last
    last=$(printf "data/%s/%s-%06d/manifest.json" "$1" "$1" $(($2 - 1)))
    [[ -f $last ]] || $P synth --preset "$1" --logs "$2" --frames "$FRAMES" --out "data/$1" --workers 2
}
stage data
synth train "$TRAIN_LOGS"
synth val "$VAL_LOGS"
synth test "$TEST_LOGS"

stage backbone
$P train-backbone --logs data/train --val-logs data/val "${BACKBONE[@]}" --out runs/backbone
.venv/bin/python scripts/ship_checkpoint.py runs/backbone/backbone sample_logs/checkpoints/backbone

# Fill the cache once, then train two decoders at a time, one thread each (faster on 2 cores
# than one run on two threads). Each run logs to runs/<run>/train.log.
stage cache
$P cache --logs data/train data/val data/test
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
queue() {  # a file of `priorlens train` flag lines, two runs at a time
    local running=0 line run
    while read -r line; do
        run=$(sed 's/.*--out \([^ ]*\).*/\1/' <<< "$line")
        mkdir -p "$run"
        echo "priorlens train $line  (log: $run/train.log)"
        # shellcheck disable=SC2086  # the line holds several flags
        $P train --logs data/train $line "${RUN[@]}" >> "$run/train.log" 2>&1 &
        running=$((running + 1))
        if ((running == 2)); then
            wait -n
            running=$((running - 1))
        fi
    done < "$1"
    wait
}
# Stage 1: every decoder from scratch with the plain set loss (runs/plain/*), the overfitting runs
# and the single-camera baseline. Stage 2: one epoch more of each decoder with the class loss
# sparing the queries the duplicate suppression removes (--spare-suppressed, docs/detector.md,
# "Crowding"), into the run folders that are shipped.
stage decoders, stage 1
queue scripts/decoder_runs.txt
stage decoders, stage 2
queue scripts/finetune_runs.txt
unset OMP_NUM_THREADS MKL_NUM_THREADS

stage ship and report
.venv/bin/python scripts/ship_detectors.py runs sample_logs/checkpoints
# The figures of the runs that are not shipped (data scale, twelve points a ray), for the report.
.venv/bin/python scripts/data_scale.py "${EVAL[@]}"
.venv/bin/python scripts/depth_runs.py "${EVAL[@]}"
$P report "${EVAL[@]}"
stage done
