#!/usr/bin/env bash
# Benchmark: the reference's training recording against the same recording extended by more dwells, for one
# material, each model evaluated on the reference's targets, states and noise. See benchmarks/recording_size.py for
# what is reported.
#
# Run: bash benchmarks/recording_size.sh REFERENCE MATERIAL "DWELLS" [OUT=/tmp/rs]
#   REFERENCE: a workspace where the default pipeline has run (e.g. the clone benchmarks/pipeline.sh leaves), with
#   this checkout's code; it is only read. MATERIAL: nylon (trained) or nitinol (fine-tuned from the reference's
#   registered nylon controller). DWELLS: the larger recording's acquire.dwells_s, the reference's first and in its
#   order (a session's noise seed follows its dwell's place in the list, so those sessions are the reference's own),
#   e.g. "20 30 40 25 35" (nylon) or "6 8 10 7 9" (nitinol). In a copy of REFERENCE under OUT the material is
#   recorded again with those dwells (acquire to split), given the reference's split pair by pair, trained, and
#   evaluated with the reference's held-out moves, τ-model, envelope and params (so its specimen's age). Each run took
#   7–8 min on the 2-core machine. The copy registers its models in its own MLflow store (MLFLOW_TRACKING_URI unset).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
ref="$(cd "$1" && pwd)"
material="$2"
dwells="$3"
out="${4:-/tmp/rs}"
py="$repo/.venv/bin/python"
export MLFLOW_DISABLE_TELEMETRY=true DO_NOT_TRACK=true
unset MLFLOW_TRACKING_URI  # a shared server would take the copy's registrations and give finetune its nylon
case "$material" in
    nylon) stage=train ;;
    nitinol) stage=finetune ;;
    *) echo "recording_size.sh: MATERIAL must be nylon or nitinol, not '$material'" >&2; exit 2 ;;
esac
out="$(realpath -m "$out")"
ws="$out/$material"
refuse() { echo "recording_size.sh: $1" >&2; exit 2; }
case "$ws/" in "$ref"/*) refuse "OUT must not be inside REFERENCE ($ref)" ;; esac
case "$ref/" in "$ws"/*) refuse "REFERENCE must not be OUT/$material, which is replaced" ;; esac
mkdir -p "$out" && rm -rf "$ws" && mkdir -p "$ws"
(cd "$ref" && tar --exclude=./.venv -cf - .) | (cd "$ws" && tar xf -)
# the reference's environment (else this checkout's): the stages run the copy's code (PYTHONPATH below)
if [ -d "$ref/.venv" ]; then ln -s "$ref/.venv" "$ws/.venv"; else ln -s "$repo/.venv" "$ws/.venv"; fi
"$py" - "$ws/params.yaml" "$material" "$dwells" <<'PY'
import sys, yaml
path, material, dwells = sys.argv[1], sys.argv[2], [float(d) for d in sys.argv[3].split()]
params = yaml.safe_load(open(path))
section = params["materials"].setdefault(material, {}) or {}
section.setdefault("acquire", {})["dwells_s"] = [int(d) if d.is_integer() else d for d in dwells]
params["materials"][material] = section
yaml.safe_dump(params, open(path, "w"), sort_keys=False)
PY
echo "== $material: acquire.dwells_s [$dwells], from $(date +%T)"
(cd "$ws" && PYTHONPATH="$ws" .venv/bin/dvc repro "split@$material" > "$ws.repro.log" 2>&1) \
    || { tail -20 "$ws.repro.log"; exit 1; }
PYTHONPATH="$repo" "$py" "$repo/benchmarks/recording_size.py" roles --reference "$ref" --larger "$ws" \
    --material "$material"
echo "== $stage, from $(date +%T)"
(cd "$ws" && PYTHONPATH="$ws" bin/stage "$stage" --material "$material" --quiet > "$ws.$stage.log" 2>&1) \
    || { tail -20 "$ws.$stage.log"; exit 1; }
grep -a "^$stage:" "$ws.$stage.log" | cut -c1-240 || true
# the reference's targets (its held-out moves), trajectories (its τ-model), envelope and specimen age (its params)
cp "$ref/params.yaml" "$ws/params.yaml"
cp "$ref/data/processed/$material/dataset/val.parquet" "$ws/data/processed/$material/dataset/val.parquet"
cp "$ref"/models/"$material"/tau_model.* "$ref/models/$material/envelope.json" "$ws/models/$material/"
echo "== evaluate, from $(date +%T)"
(cd "$ws" && PYTHONPATH="$ws" bin/stage evaluate --material "$material" --quiet > "$ws.eval.log" 2>&1) \
    || { tail -20 "$ws.eval.log"; exit 1; }
grep -a "^evaluate: [0-9]* targets" "$ws.eval.log" | cut -c1-200 || true
PYTHONPATH="$repo" "$py" "$repo/benchmarks/recording_size.py" report --reference "$ref" --larger "$ws" \
    --material "$material"
