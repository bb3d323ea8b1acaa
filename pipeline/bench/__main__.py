"""``python -m pipeline.bench``: print every bench parameter with its value, unit and source (Markdown)."""

from __future__ import annotations

from pipeline.bench.camera import CameraParams
from pipeline.bench.nitinol import NitinolActuator
from pipeline.bench.nylon import NylonActuator
from pipeline.bench.params import describe


def parameter_table() -> str:
    lines = []
    for title, record in (("Nylon actuator (`bench.overrides`, material nylon)", NylonActuator()),
                          ("Nitinol wire (`bench.overrides`, material nitinol)", NitinolActuator()),
                          ("Camera (`bench.camera`)", CameraParams())):
        lines += [f"### {title}", "", "| parameter | default | unit | source |", "| --- | --- | --- | --- |"]
        lines += [f"| `{r['name']}` | {r['value']:.6g} | {r['unit']} | {r['source']} |" if isinstance(r["value"], float)
                  else f"| `{r['name']}` | {r['value']} | {r['unit']} | {r['source']} |" for r in describe(record)]
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(parameter_table())
