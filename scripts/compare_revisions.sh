#!/usr/bin/env bash
# Do two revisions give bit-identical results for the same commands?
#
#   scripts/compare_revisions.sh REV_A REV_B [WORKDIR]
#
# Checks out both revisions into temporary git worktrees and runs the same small set of `regbench run` commands
# with each (several splits and methods, a few pairs each; KITTI on ../shared/data/kitti when present, a generated
# 3DMatch fixture). It compares what the runs stored: pairs.csv less the wall-clock (time_s, prep_s) and memory columns (which
# differ between any two runs), summary.json's metrics (key order included) less time and memory, the run
# identity (fingerprint, folder name, resolved config) and `regbench list` output. Then it gives B's stores A's
# timings and metadata and compares `regbench report` in md / csv / latex (both threshold presets) byte for byte.
# Exits 1 on any difference. WORKDIR keeps REV_A's outputs for the next call (REV_B's are always redone).
# Not a test: later revisions change numbers on purpose; use it for refactors that must not.
set -uo pipefail
REV_A=${1:?usage: compare_revisions.sh REV_A REV_B [WORKDIR]}
REV_B=${2:?usage: compare_revisions.sh REV_A REV_B [WORKDIR]}
REPO=$(git rev-parse --show-toplevel)
PYTHON=${PYTHON:-$REPO/.venv/bin/python}
[ -x "$PYTHON" ] || PYTHON=/work/main/.venv/bin/python
WORK=${3:-$(mktemp -d /tmp/regbench-compare.XXXXXX)}
KITTI=${KITTI_ROOT:-$REPO/../shared/data/kitti}
[ -d "$KITTI" ] || KITTI=/work/shared/data/kitti
export OMP_NUM_THREADS=1 PYTHONHASHSEED=0 COLUMNS=140
mkdir -p "$WORK"

checkout() {  # rev dir
    if [ ! -d "$2" ]; then git -C "$REPO" worktree add --detach -q "$2" "$1"; fi
}

# A 3DMatch fixture (one scene, five fragments), written once with REV_A's test helper.
fixture() {
    [ -d "$WORK/3dm" ] && return
    (cd "$WORK/src_a" && PYTHONPATH=$PWD "$PYTHON" -c "
from pathlib import Path; from tests.test_threedmatch import write_3dmatch; write_3dmatch(Path('$WORK/3dm'))")
}

run_all() {  # src out
    local src=$1 out=$2 rb
    rb() {  # a failing command stops the comparison with its output
        (cd "$src" && PYTHONPATH=$src "$PYTHON" -m regbench.cli "$@") > "$out/.last.log" 2>&1 \
            || { echo "FAILED in $src: regbench $*" >&2; tail -20 "$out/.last.log" >&2; exit 1; }
    }
    [ -f "$out/.done" ] && return  # kept from an earlier call with the same WORKDIR (a fixed revision)
    rm -rf "$out"; mkdir -p "$out"
    rb run -m icp-p2l --split sim --limit 3 --out "$out/sim-icp-p2l"
    rb run -m gicp --split sim-noise --limit 3 --seed 3 --out "$out/simnoise-gicp"
    rb run -m small-gicp --split sim-synthetic --limit 3 --out "$out/simsyn-smallgicp" --workers 2
    rb run -m icp --split sim --limit 2 --perturb se3:yaw_deg=10 --perturb dropout:fraction=0.3 \
        --out "$out/sim-icp-perturb"
    rb run -m posdiffnet --split sim --limit 2 --out "$out/sim-posdiffnet"
    if [ -d "$KITTI/sequences/00" ]; then
        rb run -m icp-p2l --split kitti -s dataset.sequences=00 --limit 3 --data-root "$KITTI" \
            --out "$out/kitti-icp-p2l"
        rb run -m identity --split kitti --gt-refine icp -s dataset.sequences=00 --limit 2 --data-root "$KITTI" \
            --out "$out/kitti-identity-refined"
    fi
    rb run -m fpfh-ransac --split 3dmatch --data-root "$WORK/3dm" --out "$out/3dm-fpfh"
    rb run -m identity --split 3dmatch --data-root "$WORK/3dm" --out "$out/3dm-identity"
    rb list methods && cp "$out/.last.log" "$out/list-methods.txt"
    rb list splits && cp "$out/.last.log" "$out/list-splits.txt"
    rb list perturbations && cp "$out/.last.log" "$out/list-perturbations.txt"
    touch "$out/.done"
}

reports() {  # src out: one report of runs whose splits agree, one of the variants
    local src=$1 out=$2 rb fmt
    rb() {
        (cd "$src" && PYTHONPATH=$src "$PYTHON" -m regbench.cli "$@") > "$out/.last.log" 2>&1 \
            || { echo "FAILED in $src: regbench $*" >&2; tail -20 "$out/.last.log" >&2; exit 1; }
    }
    local main=() variants=()
    for d in "$out"/*/; do
        case $(basename "$d") in sim-icp-perturb|kitti-identity-refined) variants+=("$d");; *) main+=("$d");; esac
    done
    for fmt in md csv latex; do
        rb report "${main[@]}" --format "$fmt" --no-plots --out "$out/report.$fmt"
        rb report "${main[@]}" --format "$fmt" --thresholds mac --no-plots --out "$out/report-mac.$fmt"
        rb report "${variants[@]}" --format "$fmt" --no-plots --out "$out/report-variants.$fmt"
    done
}

checkout "$REV_A" "$WORK/src_a"
rm -rf "$WORK/out_b"; git -C "$REPO" worktree remove --force "$WORK/src_b" 2>/dev/null || true
checkout "$REV_B" "$WORK/src_b"
fixture
echo "running $REV_A ..." >&2; run_all "$WORK/src_a" "$WORK/out_a"
[ -f "$WORK/out_a/report.md" ] || reports "$WORK/src_a" "$WORK/out_a"
echo "running $REV_B ..." >&2; run_all "$WORK/src_b" "$WORK/out_b"

# 1. What the runs stored: pairs.csv (less the wall-clock columns), summary.json's metrics (less time and
#    memory) and the run identity. Then B's stores get A's timings and metadata, so that the reports, which
#    print both, can be compared byte for byte.
"$PYTHON" - "$WORK/out_a" "$WORK/out_b" <<'PY'
import csv, json, sqlite3, sys
from pathlib import Path

a, b = Path(sys.argv[1]), Path(sys.argv[2])
VOLATILE = {"time_s", "prep_s", "mem_mb", "finished_at"}
bad = 0

def say(msg):
    global bad
    bad += 1
    print("DIFF", msg)

def table(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [k for k, name in enumerate(rows[0]) if name not in VOLATILE]
    return [[r[k] for k in keep] for r in rows]

def scrub(obj):
    if isinstance(obj, dict):
        return {k: scrub(v) for k, v in obj.items() if k not in {"time", "memory"}}
    return obj

runs = sorted(p.name for p in a.iterdir() if p.is_dir())
if sorted(p.name for p in b.iterdir() if p.is_dir()) != runs:
    say(f"different run folders: {runs} vs {sorted(p.name for p in b.iterdir() if p.is_dir())}")
for name in runs:
    pa, pb = a / name / "pairs.csv", b / name / "pairs.csv"
    if not pb.exists():
        say(f"{name}: no pairs.csv in B"); continue
    if table(pa) != table(pb):
        say(f"{name}/pairs.csv differs")
    sa, sb = json.loads((a / name / "summary.json").read_text()), json.loads((b / name / "summary.json").read_text())
    if json.dumps(scrub(sa["metrics"])) != json.dumps(scrub(sb["metrics"])):  # key order included
        say(f"{name}/summary.json metrics differ")
    ma, mb = sa["meta"], sb["meta"]
    ma["command"] = [str(c).replace(str(a), str(b)) for c in ma.get("command", [])]  # --out differs
    for key in ("fingerprint", "run_id", "method", "split", "method_config", "split_config", "seed",
                "gt_provenance", "split_description", "method_description", "command", "limit", "workers",
                "threads", "timeout_s", "data_root"):
        if ma.get(key) != mb.get(key):
            say(f"{name}/summary.json meta[{key!r}]: {ma.get(key)!r} vs {mb.get(key)!r}")
    if list(ma) != list(mb):
        say(f"{name}/summary.json meta keys differ: {list(ma)} vs {list(mb)}")
    # B gets A's timings and metadata (environment, dates, revision)
    with sqlite3.connect(a / name / "results.sqlite") as da, sqlite3.connect(b / name / "results.sqlite") as db:
        for pair_id, t, p, m, f in da.execute("SELECT pair_id, time_s, prep_s, mem_mb, finished_at FROM pairs"):
            db.execute("UPDATE pairs SET time_s = ?, prep_s = ?, mem_mb = ?, finished_at = ? WHERE pair_id = ?",
                       (t, p, m, f, pair_id))
        db.execute("DELETE FROM run")
        db.executemany("INSERT INTO run VALUES (?, ?)", da.execute("SELECT key, value FROM run").fetchall())
for f in ("list-methods.txt", "list-splits.txt", "list-perturbations.txt"):
    if (a / f).read_text() != (b / f).read_text():
        say(f"{f} differs")
print(f"{len(runs)} runs compared: {'identical' if not bad else f'{bad} differences'}")
sys.exit(1 if bad else 0)
PY
status=$?

# 2. The reports, byte for byte.
reports "$WORK/src_b" "$WORK/out_b"
for f in "$WORK"/out_a/report*.*; do
    if ! cmp -s "$f" "$WORK/out_b/$(basename "$f")"; then
        echo "DIFF $(basename "$f")"; diff "$f" "$WORK/out_b/$(basename "$f")" | head -20; status=1
    fi
done
[ $status = 0 ] && echo "reports identical; $REV_A and $REV_B agree" || echo "$REV_A and $REV_B DIFFER"
exit $status
