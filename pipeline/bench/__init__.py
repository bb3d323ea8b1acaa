"""The simulated bench: a physics-based digital twin of the paper's rig.

It stands in for the rig behind the raw data contract (:mod:`pipeline.contract`): thermal model (paper eq. 2),
strain with hysteresis and creep, resistance with coil contact (eq. 3), constant power/voltage/current
sources, seeded variability, and a camera that renders real video files.
"""

from __future__ import annotations

from typing import Any

from pipeline.bench.camera import CameraParams
from pipeline.bench.nitinol import NitinolActuator
from pipeline.bench.nylon import NylonActuator
from pipeline.bench.params import with_overrides

MATERIALS: dict[str, type] = {"nylon": NylonActuator, "nitinol": NitinolActuator}


def build_bench(material: str, overrides: dict[str, Any] | None = None,
                camera: dict[str, Any] | None = None) -> tuple[Any, CameraParams]:
    """The actuator and camera records with ``params.yaml`` overrides applied.

    Raises ``ValueError`` naming an unknown material or a bad override key or value.
    """
    if material not in MATERIALS:
        raise ValueError(f"unknown material '{material}' (known: {', '.join(MATERIALS)})")
    try:
        actuator = with_overrides(MATERIALS[material](), overrides or {})
        cam = with_overrides(CameraParams(), camera or {})
    except (KeyError, TypeError) as exc:
        raise ValueError(str(exc).strip("'\"")) from None
    return actuator, cam
