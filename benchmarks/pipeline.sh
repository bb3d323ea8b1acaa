#!/usr/bin/env bash
# Benchmark: the whole default pipeline (both materials, paper-scale training) from a fresh clone.
# Goal (issue 9): `make run` finishes in ≤ 15 min on the 2-core machine after installation, and a second
# `dvc repro` with nothing changed is a no-op in seconds. Per-stage times come from DVC's own output, each
# "Running stage" line timestamped as it arrives. Writes benchmarks/results/pipeline.json.
# Run: bash benchmarks/pipeline.sh [clone-folder]   (default: a new temporary folder; it is left in place)
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
clone="${1:-$(mktemp -d /tmp/pipeline-bench.XXXXXX)}"
git clone -q "$repo" "$clone"
cd "$clone"
if [ -d "$repo/.venv" ] && [ ! -e .venv ]; then
    # installation is not what is timed: reuse the repository's environment (an editable install points at the
    # repository, so put this clone's package first)
    ln -s "$repo/.venv" .venv
    export PYTHONPATH="$clone"
else
    make install
fi
export MLFLOW_DISABLE_TELEMETRY=true DO_NOT_TRACK=true PATH="$clone/.venv/bin:$PATH"
stamp() { .venv/bin/python -u -c '
import sys, time, json, re
start = time.time(); stages = []
for line in sys.stdin:
    sys.stdout.write(line); sys.stdout.flush()
    m = re.match(r"Running stage \x27(.+)\x27:", line)
    if m:
        stages.append([m.group(1), time.time() - start])
json.dump({"stages": stages, "total_s": time.time() - start}, open(sys.argv[1], "w"))
' "$1"; }
.venv/bin/dvc repro 2>&1 | stamp /tmp/pipeline-first.json
.venv/bin/dvc repro 2>&1 | stamp /tmp/pipeline-second.json
git show HEAD:dvc.lock > /tmp/pipeline-committed.lock 2>/dev/null || : > /tmp/pipeline-committed.lock
.venv/bin/python - "$repo" <<'PY'
import json, sys
import yaml
sys.path.insert(0, f"{sys.argv[1]}/benchmarks")
from _common import machine, save


def outputs(text: str) -> dict[str, str]:
    """Every stage output's hash in a dvc.lock."""
    stages = (yaml.safe_load(text) or {}).get("stages", {})
    return {o["path"]: o.get("md5", "") for stage in stages.values() for o in stage.get("outs", [])}


# reproducibility: which outputs this run wrote differently from the commit's dvc.lock (outputs that carry timings or
# MLflow run IDs always do; a dataset, a video or a model that does means the run did not reproduce the commit)
committed, fresh = outputs(open("/tmp/pipeline-committed.lock").read()), outputs(open("dvc.lock").read())
changed = sorted(p for p in fresh if p in committed and committed[p] != fresh[p])
first, second = json.load(open("/tmp/pipeline-first.json")), json.load(open("/tmp/pipeline-second.json"))
starts = first["stages"] + [["end", first["total_s"]]]
per_stage = {name: round(starts[i + 1][1] - t, 1) for i, (name, t) in enumerate(starts[:-1])}
result = {"benchmark": "pipeline", "machine": machine(), "command": "bash benchmarks/pipeline.sh",
          "first_repro_s": round(first["total_s"], 1), "first_repro_min": round(first["total_s"] / 60, 2),
          "per_stage_s": per_stage, "second_repro_s": round(second["total_s"], 1),
          "second_repro_ran_stages": [s[0] for s in second["stages"]], "goal_min": 15.0,
          "meets_goal": first["total_s"] <= 15 * 60 and not second["stages"],
          "outputs_compared": len([p for p in fresh if p in committed]), "outputs_changed": changed}
path = save("pipeline", result)
for name, seconds in per_stage.items():
    print(f"{name:20s} {seconds:7.1f} s")
print(f"first dvc repro {result['first_repro_min']:.2f} min; second {result['second_repro_s']:.1f} s "
      f"(stages run: {result['second_repro_ran_stages'] or 'none'}); saved {path}")
print(f"outputs that differ from the commit's dvc.lock: {len(changed)} of {result['outputs_compared']}"
      + "".join(f"\n  {p}" for p in changed))
PY
