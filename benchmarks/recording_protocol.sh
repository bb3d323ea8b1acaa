#!/usr/bin/env bash
# Benchmark: nylon's training recording in the paper's one session per dwell against sessions of N transitions from
# rest (params.yaml: acquire.session_transitions), over several recordings of each, every model evaluated on the same
# targets, states and noise. See benchmarks/recording_protocol.py for what is compared and reported.
#
# Run: bash benchmarks/recording_protocol.sh REFERENCE [N=11] [REPLICATES=3] [OUT=/tmp/rp]
#   REFERENCE: a workspace where the default pipeline has run (e.g. the clone benchmarks/pipeline.sh leaves), with
#   this checkout's code. It is replicate 0 of the paper's protocol and gives every evaluation its targets, its
#   τ-model, its envelope and its specimen's age; it is only read. Each other workspace is a copy of it under OUT in
#   which nylon's chain is re-run from acquire to train (about 4 min on the 2-core machine) and then evaluated (about
#   1.5 min).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
ref="$(cd "$1" && pwd)"
n="${2:-11}"
replicates="${3:-3}"
out="${4:-/tmp/rp}"
seed="$(cd "$ref" && "$repo/.venv/bin/python" -c 'import yaml; print(yaml.safe_load(open("params.yaml"))["acquire"]["seed"])')"
export MLFLOW_DISABLE_TELEMETRY=true DO_NOT_TRACK=true
mkdir -p "$out"
paper=("$ref") cut=()
set_acquire() {  # the workspace's acquire.seed and acquire.session_transitions
    "$repo/.venv/bin/python" - "$1/params.yaml" "$2" "$3" <<'PY'
import re, sys
path, seed, per = sys.argv[1], sys.argv[2], sys.argv[3]
text = open(path).read()
head, rest = text.split("\nacquire:", 1)
block, tail = re.split(r"\n(?=\S)", rest, maxsplit=1)
block = re.sub(r"(\n  seed: )\d+", rf"\g<1>{seed}", block)
if re.search(r"\n  session_transitions: ", block):
    block = re.sub(r"(\n  session_transitions: )\d+", rf"\g<1>{per}", block)
else:
    block += f"\n  session_transitions: {per}"
open(path, "w").write(head + "\nacquire:" + block + "\n" + tail)
PY
}
replicate() {  # replicate() NAME SEED PER: record, train and evaluate one workspace on the reference's targets
    local ws="$out/$1"
    rm -rf "$ws" && cp -a "$ref" "$ws"
    set_acquire "$ws" "$2" "$3"
    echo "== $1: acquire.seed $2, session_transitions $3, from $(date +%T)"
    (cd "$ws" && PYTHONPATH="$ws" .venv/bin/dvc repro train > "$ws.repro.log" 2>&1) || { tail -20 "$ws.repro.log"; exit 1; }
    grep -a "denoise:\|split:\|train:" "$ws.repro.log" | grep -av "%|" | cut -c1-200 || true
    # the reference's targets (its held-out moves), trajectories (its τ-model), specimen (its age) and envelope: a
    # model's envelope spans its own training trajectories, so it moves with the recording; with the reference's,
    # no model refuses a target another plays, and every model plays the same sequence programs
    cp "$ref/data/processed/nylon/dataset/val.parquet" "$ws/data/processed/nylon/dataset/val.parquet"
    cp "$ref"/models/nylon/tau_model.* "$ref/models/nylon/envelope.json" "$ws/models/nylon/"
    set_acquire "$ws" "$seed" 0
    (cd "$ws" && PYTHONPATH="$ws" bin/stage evaluate --material nylon > "$ws.eval.log" 2>&1) \
        || { tail -20 "$ws.eval.log"; exit 1; }
    grep -a "^evaluate: 144\|^evaluate: [0-9]* targets" "$ws.eval.log" | cut -c1-200 || true
}
replicate "cut_0" "$seed" "$n"
cut+=("$out/cut_0")
for r in $(seq 1 $((replicates - 1))); do
    replicate "paper_$r" $((seed + r)) 0
    replicate "cut_$r" $((seed + r)) "$n"
    paper+=("$out/paper_$r") cut+=("$out/cut_$r")
done
PYTHONPATH="$repo" "$repo/.venv/bin/python" "$repo/benchmarks/recording_protocol.py" --reference "$ref" \
    --paper "${paper[@]}" --cut "${cut[@]}" --session-transitions "$n"
