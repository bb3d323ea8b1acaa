"""The simulated bench: a physics-based digital twin of the paper's rig.

It stands in for the rig behind the raw data contract (:mod:`pipeline.contract`): thermal model (paper eq. 2),
strain with hysteresis and creep, resistance with coil contact (eq. 3), constant power/voltage/current
sources, seeded variability, and a camera that renders real video files. Materials are plugins
(:mod:`pipeline.bench.material`): ``pipeline/bench/materials/<name>.py``, or the module ``bench.plugin`` names.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from pipeline.bench.camera import CameraParams
from pipeline.bench.material import Material
from pipeline.bench.params import with_overrides
from pipeline.errors import PipelineError

BUILTIN_PACKAGE = "pipeline.bench.materials"


class BenchError(PipelineError):
    """An unknown material, a plugin that is not one, or a bench override that names no parameter."""


def builtin_materials() -> list[str]:
    """The materials that ship with the bench (the modules of ``pipeline/bench/materials/``)."""
    package = importlib.import_module(BUILTIN_PACKAGE)
    return sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_"))


def material_class(material: str, plugin: str | None = None) -> type:
    """The parameter record class of ``material``: ``MATERIAL`` of its plugin module."""
    module_name = plugin or f"{BUILTIN_PACKAGE}.{material}"
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if plugin is None and exc.name == module_name:
            raise BenchError(f"unknown material '{material}' (known: {', '.join(builtin_materials())}; or name a "
                             "module with bench.plugin)") from None
        raise
    cls = getattr(module, "MATERIAL", None)
    if cls is None:
        raise BenchError(f"bench plugin {module_name} defines no MATERIAL (its material's parameter record class)")
    return cls


def build_bench(material: str, overrides: dict[str, Any] | None = None, camera: dict[str, Any] | None = None,
                plugin: str | None = None) -> tuple[Material, CameraParams]:
    """The actuator and camera records with ``params.yaml`` overrides applied.

    Raises :class:`BenchError` naming an unknown material or a bad override key or value.
    """
    cls = material_class(material, plugin)
    try:
        actuator = with_overrides(cls(), overrides or {})
        cam = with_overrides(CameraParams(), camera or {})
    except (KeyError, TypeError) as exc:
        raise BenchError(str(exc).strip("'\"")) from None
    return actuator, cam
