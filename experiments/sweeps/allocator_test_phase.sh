#!/bin/bash
# What bevpr.train does to the allocator before its test, under cpu_allocator=reuse (docs/performance.md, "The CPU
# allocator"). One run per call: the vanilla encoder with fusion=lidar, seed 0 (the slowest BEV default run),
# timed with /usr/bin/time; the resident memory of the largest python process on the machine is sampled every 2 s
# (so run nothing else beside it).
#   VARIANT   trim:  bevpr.allocator.release_for_inference as it is (malloc_trim(0), reuse thresholds kept)
#             thresholds128k: the former release (glibc's 128 KiB mmap and trim thresholds for the test, then trim)
#             keep:  nothing before the test
#   POLAR_MB  callbacks.recall.max_polar_mb (1024 the default: the polar BEVs are not kept; 4096 keeps them)
#   REPEAT    optional: a repeat number, archived as <...>_r<REPEAT> (another run of the same cell)
#   MODE      train: a whole training; test: a resumed test-only run of the finished training in $CKPT_RUN
#             (its folder is copied first), the case in which the heap once grew to 15.9 GB
# Archive: experiments/results/runs/allocator_test_phase/<VARIANT>_<POLAR_MB>_<MODE>[_r<REPEAT>]/ (time.txt: wall s, user s,
# system s, peak RSS KB; rss.txt; train.log; summary.json with the test phase's seconds from the log). An
# archived run is not rerun. Commits nothing.
# Usage: VARIANT=trim POLAR_MB=1024 MODE=train experiments/sweeps/allocator_test_phase.sh   (from the repo root)
set -eu
VARIANT=${VARIANT:?trim, thresholds128k or keep}
POLAR_MB=${POLAR_MB:-1024}
MODE=${MODE:-train}
ROOT=$PWD
REPEAT=${REPEAT:-}
NAME=${VARIANT}_${POLAR_MB}_${MODE}${REPEAT:+_r$REPEAT}
A=$ROOT/experiments/results/runs/allocator_test_phase/$NAME
D=$ROOT/outputs/allocator_test_phase/$NAME
[ -f "$A/summary.json" ] && { echo "$NAME: archived, not rerun"; exit 0; }
case $VARIANT in
  trim) PATCH="pass" ;;
  keep) PATCH="import bevpr.allocator as a; a.release_for_inference = lambda: 'release skipped (experiment)'" ;;
  thresholds128k) PATCH="import bevpr.allocator as a, ctypes
def _former():
    libc = ctypes.CDLL('libc.so.6')
    libc.mallopt(-3, 128 * 1024); libc.mallopt(-1, 128 * 1024); libc.malloc_trim(0)
    return 'former release (experiment): 128 KiB thresholds set for the test, heap trimmed'
a.release_for_inference = _former" ;;
  *) echo "VARIANT=$VARIANT: expected trim, thresholds128k or keep" >&2; exit 2 ;;
esac
rm -rf "$D"; mkdir -p "$(dirname "$D")"
CK=""
if [ "$MODE" = test ]; then
  : "${CKPT_RUN:?MODE=test needs CKPT_RUN, the output folder of a finished run of the same command}"
  cp -r "$CKPT_RUN" "$D"; rm -f "$D"/train.log "$D"/test_*.json "$D"/test_queries.csv
  CK=",'ckpt_path=$D/checkpoints/last.ckpt'"
else
  mkdir -p "$D"
fi
(while sleep 2; do ps -o rss= -C python | sort -n | tail -1 | awk -v t="$(date +%s)" '{print t, $1}'; done) > "$D/rss.txt" 2>/dev/null &
MON=$!
trap 'kill $MON 2>/dev/null' EXIT  # the sampler stops however the run ends
/usr/bin/time -f "%e %U %S %M" -o "$D/time.txt" python -c "$PATCH
import sys
sys.argv = ['bevpr.train', 'encoder=vanilla', 'fusion=lidar', 'seed=0', 'hydra.run.dir=$D',
            'callbacks.recall.max_polar_mb=$POLAR_MB'$CK]
from bevpr.train import main
main()" > "$D/console.log" 2>&1
python - "$D" "$VARIANT" "$POLAR_MB" "$MODE" "${REPEAT:-1}" <<'EOF'
import json, re, subprocess, sys
from datetime import datetime
from pathlib import Path

d, variant, polar, mode, repeat = Path(sys.argv[1]), *sys.argv[2:]
stamp = lambda line: datetime.strptime(line[1:24], "%Y-%m-%d %H:%M:%S,%f")
lines = (d / "train.log").read_text().splitlines()
start = next(stamp(x) for x in lines if "test split:" in x)
end = next(stamp(x) for x in lines if "test recall" in x)
wall, user, system, rss_kb = (float(v) for v in (d / "time.txt").read_text().split())
waits = [re.search(r"of ([\d.]+)s;", x) for x in lines if "data waiting" in x]  # the training steps' seconds
steps = float(waits[0].group(1)) if waits and waits[0] and mode == "train" else None
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
out = {
    "variant": variant, "max_polar_mb": int(polar), "mode": mode, "repeat": int(repeat), "commit": commit,
    "test_phase_s": round((end - start).total_seconds(), 1), "wall_s": wall, "user_s": user, "system_s": system,
    "peak_rss_gb": round(rss_kb / 1e6, 2), "train_steps_s": steps,
    "test_recall": next(x.split("query: ")[1] for x in lines if "test recall" in x),
}
(d / "summary.json").write_text(json.dumps(out, indent=1) + "\n")
print(json.dumps(out))
EOF
mkdir -p "$A"
cp "$D"/{time.txt,rss.txt,train.log,summary.json} "$A"/
