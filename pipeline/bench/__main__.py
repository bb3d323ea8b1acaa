"""``python -m pipeline.bench``: print every bench parameter with its value, unit and source (Markdown)."""

from __future__ import annotations

from pipeline.bench import builtin_materials, material_class
from pipeline.bench.camera import CAMERA_IDEAL, CameraParams
from pipeline.bench.params import describe


def parameter_table() -> str:
    records = []
    for material in builtin_materials():
        cls = material_class(material)
        title = (cls.__doc__ or material).split("\n")[0].rstrip(".")
        records.append((f"{title} (`bench.overrides`, material {material})", cls()))
    lines = []
    for title, record in (*records, ("Camera (`bench.camera`)", CameraParams())):
        lines += [f"### {title}", "", "| parameter | default | unit | source |", "| --- | --- | --- | --- |"]
        lines += [f"| `{r['name']}` | {r['value']:.6g} | {r['unit']} | {r['source']} |" if isinstance(r["value"], float)
                  else f"| `{r['name']}` | {r['value']} | {r['unit']} | {r['source']} |" for r in describe(record)]
        lines.append("")
    for material in builtin_materials():
        batch = getattr(material_class(material), "BATCH", {})
        lines += [f"### Batch variation of {material} (`bench.specimen`)", "",
                  "| parameter | draw | std | source |", "| --- | --- | --- | --- |"]
        lines += [f"| `{name}` | {kind} | {std:g} | {source} |" for name, (kind, std, source) in sorted(batch.items())]
        lines.append("")
    ideal = [(m, getattr(material_class(m), "IDEAL", {})) for m in builtin_materials()] + [("camera", CAMERA_IDEAL)]
    lines += ["### The ideal profile (`bench.profile: ideal`)", "", "| record | parameter | value |",
              "| --- | --- | --- |"]
    lines += [f"| {m} | `{k}` | {v:.6g} |" if isinstance(v, float) else f"| {m} | `{k}` | {v} |"
              for m, overrides in ideal for k, v in overrides.items()]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(parameter_table())
