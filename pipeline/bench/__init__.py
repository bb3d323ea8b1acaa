"""The simulated bench: a physics-based digital twin of the paper's rig.

It stands in for the rig behind the raw data contract (:mod:`pipeline.contract`): thermal model (paper eq. 2),
strain with hysteresis and creep, resistance with coil contact (eq. 3), constant power/voltage/current
sources, seeded variability, and a camera that renders real video files. Materials are plugins
(:mod:`pipeline.bench.material`): ``pipeline/bench/materials/<name>.py``, or the module ``bench.plugin`` names.
"""

from __future__ import annotations

import importlib
import math
import pkgutil
import zlib
from typing import Any

import numpy as np

from pipeline.bench.camera import CAMERA_IDEAL, CameraParams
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


def _get(record: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        record = getattr(record, part)
    return record


def specimen_overrides(record: Any, material: str, specimen: int) -> dict[str, float]:
    """One specimen of the material's production batch: every parameter its ``BATCH`` lists, drawn around the
    nominal value (relative: log-normal, median the nominal; absolute: normal). Seeded by material and index only, so
    a specimen is the same muscle in every stage and every run."""
    batch = getattr(type(record), "BATCH", {})
    rng = np.random.default_rng(np.random.SeedSequence([zlib.crc32(material.encode()), specimen]))
    out = {}
    for name in sorted(batch):
        kind, std, _ = batch[name]
        nominal = float(_get(record, name))
        z = float(rng.standard_normal())
        out[name] = nominal * math.exp(std * z) if kind == "relative" else nominal + std * z
    return out


def build_bench(material: str, overrides: dict[str, Any] | None = None, camera: dict[str, Any] | None = None,
                plugin: str | None = None, profile: str = "realistic",
                specimen: int = 0) -> tuple[Material, CameraParams]:
    """The actuator and camera records: the ``realistic`` profile draws ``specimen`` from the material's batch, the
    ``ideal`` one is the quiet bench of earlier versions (nominal values, the material's and camera's ``IDEAL``
    overrides); then the ``params.yaml`` overrides apply.

    Raises :class:`BenchError` naming an unknown material or profile, or a bad override key or value.
    """
    cls = material_class(material, plugin)
    if profile not in ("realistic", "ideal"):
        raise BenchError(f"unknown bench profile '{profile}' (realistic or ideal)")
    try:
        actuator, cam = cls(), CameraParams()
        if profile == "ideal":
            actuator = with_overrides(actuator, getattr(cls, "IDEAL", {}))
            cam = with_overrides(cam, CAMERA_IDEAL)
        else:
            actuator = with_overrides(actuator, specimen_overrides(actuator, material, specimen))
        actuator = with_overrides(actuator, overrides or {})
        cam = with_overrides(cam, camera or {})
    except (KeyError, TypeError) as exc:
        raise BenchError(str(exc).strip("'\"")) from None
    return actuator, cam


def bench_for(section: Any, specimen: int | None = None) -> tuple[Material, CameraParams]:
    """:func:`build_bench` from ``params.yaml``'s bench section (``specimen`` overrides its ``specimen``)."""
    return build_bench(section.material, section.overrides, section.camera, section.plugin, section.profile,
                       section.specimen if specimen is None else specimen)

