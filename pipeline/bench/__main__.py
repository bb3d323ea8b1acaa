"""``python -m pipeline.bench``: print every bench parameter with its value, unit and source (Markdown)."""

from __future__ import annotations

from pipeline.bench import builtin_materials, material_class
from pipeline.bench.camera import CameraParams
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
    return "\n".join(lines)


if __name__ == "__main__":
    print(parameter_table())
