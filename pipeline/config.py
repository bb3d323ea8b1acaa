"""``params.yaml``: one section per stage, validated on load.

Every stage reads its knobs through :func:`load_params`; a wrong type or an out-of-range value stops the
stage before it does any work, with an error that names the key and the value. Profiles (``tiny`` for tests
and a first try) are partial overrides merged onto the defaults: ``python -m pipeline.config profile tiny``.

These sections are the one definition of every knob: the science modules take their settings from them (a
tracker from :class:`TrackSection`, the τ-fit from :class:`DenoiseSection`), never from defaults of their own.
The materials the pipeline runs for are the keys of ``params.yaml: materials`` (:func:`materials`); ``dvc.yaml``
iterates over the same mapping.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline.errors import PipelineError
from pipeline.model.numpy_ensemble import INPUT_KINDS  # numpy only: the runner bundle's own list
from pipeline.paths import PACKAGE_ROOT, PARAMS_FILE

PROFILES_DIR = Path(__file__).parent / "profiles"
ALIAS_PATTERN = r"^[A-Za-z][A-Za-z0-9_-]*$"
NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_-]*$"


class ConfigError(PipelineError):
    """``params.yaml`` is missing, malformed, or holds a bad value."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BenchSection(_Section):
    """The simulated bench: material model and camera, with dotted overrides of their documented defaults.

    ``plugin`` names the module that simulates the material (default ``pipeline.bench.materials.<material>``).
    """

    material: str = Field("nylon", pattern=NAME_PATTERN)
    plugin: str | None = Field(None, pattern=r"^[A-Za-z_][A-Za-z0-9_.]*$")
    profile: Literal["realistic", "ideal"] = "realistic"  # ideal: the quiet bench of earlier versions (known answers)
    specimen: int = Field(0, ge=0)  # which muscle of the material's production batch (realistic profile)
    overrides: dict[str, Any] = Field(default_factory=dict)
    camera: dict[str, Any] = Field(default_factory=dict)


class RegistrySection(_Section):
    """A controller in the MLflow registry: its name (``{material}`` is filled in), the alias to use, and whether
    a version without that alias may be used anyway (``force``: then the ``fallback_alias``'s version)."""

    name: str = Field("controller-{material}", min_length=1)
    alias: str = Field("candidate", pattern=ALIAS_PATTERN)
    force: bool = False
    fallback_alias: str = Field("candidate", pattern=ALIAS_PATTERN)

    def model_name(self, material: str) -> str:
        return self.name.format(material=material)


class LevelGrid(_Section):
    min: float = Field(0.0, ge=0)
    max: float = Field(4.0, gt=0, le=36 * 8)
    step: float = Field(0.4, gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> LevelGrid:
        if self.max <= self.min:
            raise ValueError(f"max ({self.max}) must be above min ({self.min})")
        return self


class AcquireSection(_Section):
    source: Literal["bench", "recorded"] = "bench"
    recorded_dir: str = "data/recordings"
    seed: int = Field(20240613, ge=0)
    levels_w: LevelGrid = LevelGrid()
    dwells_s: list[float] = Field(default_factory=lambda: [20.0, 30.0, 40.0], min_length=1)
    precondition_s: float = Field(60.0, ge=0)
    session_transitions: int = Field(0, ge=0)  # > 0: each dwell's circuit in sessions of at most this many, from rest
    log_rate_hz: float = Field(10.0, gt=0, le=1000)
    workers: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _positive_dwells(self) -> AcquireSection:
        for i, d in enumerate(self.dwells_s):
            if not d >= 2.0:
                raise ValueError(f"dwells_s[{i}] = {d}: every dwell must be at least 2 s")
        return self


class TrainingProtocol(_Section):
    base_w: float = Field(0.1, ge=0)
    amplitudes_w: list[float] = Field(default_factory=lambda: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], min_length=1)
    step_s: float = Field(30.0, gt=0)


class CycleProtocol(_Section):
    max_w: float = Field(6.0, gt=0)
    step_w: float = Field(0.5, gt=0)
    dwell_s: float = Field(30.0, gt=0)
    cycles: int = Field(2, ge=1, le=10)


class SourceComparison(_Section):
    """Constant power, voltage and current set to deliver ``power_w`` at ambient, held for ``duration_s``; and
    again at the paper's high power, where constant voltage runs away."""

    power_w: float = Field(2.0, gt=0)
    high_power_w: float = Field(6.0, gt=0)
    duration_s: float = Field(180.0, gt=0)


class VariabilityCheck(_Section):
    """How non-deterministic the bench is: repeats of one move, a held position's jitter, specimens' strokes."""

    move_mm: float = Field(4.0, gt=0)
    p_from_w: float = Field(1.0, ge=0)
    runs: int = Field(5, ge=2)
    precondition_s: float = Field(60.0, ge=0)
    dwell_s: float = Field(30.0, gt=0)
    hold_power_w: float = Field(2.0, ge=0)
    hold_s: float = Field(20.0, gt=0)
    specimens: int = Field(8, ge=2)
    stroke_power_w: float = Field(4.0, gt=0)


class CharacterizeSection(_Section):
    seed: int = Field(7, ge=0)
    training: TrainingProtocol = TrainingProtocol()
    cycle: CycleProtocol = CycleProtocol()
    sources: SourceComparison = SourceComparison()
    variability: VariabilityCheck = VariabilityCheck()


class SyncSection(_Section):
    """``video_start_in_log_s: "auto"``: where the video starts on the power log's clock, estimated by the track stage
    from the motion (:func:`pipeline.vision.sync.estimate_video_offset` documents the method)."""

    search_s: float = Field(60.0, gt=0)  # offsets searched: ± this around the log's clock origin
    min_confidence: float = Field(1.5, ge=1)  # best peak / best competing peak below this: refused
    exclusion_s: float = Field(5.0, gt=0)  # a competing peak lies farther than this from the best
    reference: Literal["power", "resistance"] = "power"  # what the log contributes: power steps or resistance
    tau_s: float = Field(10.0, gt=0)  # the power reference's first-order response time
    delay_s: float = Field(2.0, ge=0)  # … and its lag behind the step (the muscle's, not the clock's)
    smooth_s: float = Field(0.2, gt=0)  # the Gaussian derivative's σ for the rates
    min_steps: int = Field(2, ge=1)  # power steps inside the video at the estimate
    min_overlap: float = Field(0.5, gt=0, le=1)  # share of the video's measured frames the log must cover


class TrackSection(_Section):
    """Marker tracking: the tracker (:class:`pipeline.vision.tracking.MarkerTracker`) reads its settings here."""

    search_px: int = Field(12, ge=1, le=500)
    min_score: float = Field(0.6, gt=0, lt=1)
    subpixel: Literal["parabolic", "gaussian"] = "gaussian"
    template_inset_px: int = Field(0, ge=0)
    max_lost_fraction: float = Field(0.02, ge=0, le=1)
    prefer: Literal["video", "tracker"] = "video"
    workers: int = Field(0, ge=0)
    sync: SyncSection = SyncSection()


class ResampleSection(_Section):
    rate_hz: float = Field(10.0, gt=0, le=1000)
    max_gap_s: float = Field(0.5, ge=0)


class DenoiseSection(_Section):
    min_points: int = Field(20, ge=4)
    min_valid_fraction: float = Field(0.8, gt=0, le=1)
    flat_mm: float = Field(0.02, ge=0)
    min_monotonicity: float = Field(0.5, ge=0, le=1)
    min_r2: float = Field(0.9, ge=0, le=1)
    tau_bounds_s: tuple[float, float] = (0.1, 200.0)
    max_delay_s: float = Field(5.0, ge=0)
    max_tau_rel_se: float = Field(0.3, gt=0)  # τ's standard error above this fraction of τ: not identified
    max_rejected_fraction: float = Field(0.1, ge=0, le=1)
    history_moves: int = Field(3, ge=0, le=20)  # the earlier holds (power, duration) recorded with each transition
    grid_size: int = Field(40, ge=2, le=1000)        # log-spaced τ candidates of the exact grid stage of the fit
    delay_grid_size: int = Field(11, ge=1, le=1000)  # dead-time candidates (one when max_delay_s is 0)

    @model_validator(mode="after")
    def _bounds(self) -> DenoiseSection:
        lo, hi = self.tau_bounds_s
        if not 0 < lo < hi:
            raise ValueError(f"tau_bounds_s = {list(self.tau_bounds_s)}: need 0 < lower < upper")
        return self


class SplitSection(_Section):
    """The dataset and its split: held-out validation, and an inner validation set carved out of training.

    ``group: pair`` keeps every (P_from, P_to) pair, at all its dwells, in one set (held-out moves); ``none`` is the
    paper's split by transition. The inner set (``inner_fraction`` of the training groups) is what every model
    choice is made on; the validation set only judges.
    """

    points: int = Field(100, ge=2, le=10000)
    group: Literal["pair", "none"] = "pair"
    val_fraction: float = Field(0.3, gt=0, lt=1)
    inner_fraction: float = Field(0.2, ge=0, lt=1)
    seed: int = Field(42, ge=0)
    stratify: bool = True


class TrainSection(_Section):
    members: int = Field(20, ge=1, le=1000)
    epochs: int = Field(10000, ge=1)
    widths: list[int] = Field(default_factory=lambda: [100, 50, 50, 20, 20, 20], min_length=1)
    batch_size: int = Field(0, ge=0)
    learning_rate: float = Field(0.002, gt=0, le=1)
    lr_decay_rate: float = Field(0.5, gt=0, le=1)
    lr_decay_epochs: int = Field(2000, ge=1)
    l2_mean: float = Field(1.2e-3, ge=0)
    l2_std: float = Field(1.2e-3, ge=0)
    seed: int = Field(2024, ge=0)
    log_every: int = Field(100, ge=1)
    inputs: list[str] = Field(default_factory=lambda: ["paper"], min_length=1)  # what the network is given
    loss: Literal["power", "displacement"] = "displacement"  # displacement: power errors weighted by (dD/dP)²
    # where dD/dP is read: pooled (one steady-state curve of all moves); branch (the move's own hysteresis branch's);
    # trajectory (on its branch, along the level's planned move: the end point's slope and τ's, Sensitivity); forward
    # (trajectory's loss weights, and every score's error through the branch's plant instead of its tangent)
    sensitivity: Literal["pooled", "branch", "trajectory", "forward"] = "pooled"
    prior: Literal["none", "branch"] = "none"  # branch: the network predicts the correction to the branch baseline
    # gp: each member's power is shrunk toward the gp baseline's GP, w·member + (1 − w)·GP, w of stack_weights chosen
    # on the inner and out-of-bag moves (pipeline/model/stack.py); branch: toward the branch baseline's curves; none:
    # the networks alone
    stack: Literal["none", "gp", "branch"] = "none"
    stack_weights: list[float] = Field(default_factory=lambda: [0.25, 0.5, 0.75, 1.0], min_length=1)
    stack_by_direction: bool = False  # w chosen for heating and for cooling moves apart (each on its own moves)
    stack_restarts: int = Field(2, ge=0)  # the GP's kernel fit restarts (evaluate.gp_restarts for the baseline)
    stack_refit: bool = False  # w chosen, the deployed target is refitted on the fit and inner rows (as a baseline)
    bootstrap: Literal["pair", "row"] = "pair"  # what a member resamples: whole (P_from, P_to) pairs, or rows
    calibration_coverage: float = Field(0.95, ge=0, lt=1)  # ±2σ covers this share of new moves (0: raw spread)
    early_stopping: bool = True  # each member keeps its weights from its best epoch on the inner validation set
    deterministic: bool = True  # bit-identical models for a seed (see pipeline.model.training.xla_steps)
    xla: bool = True  # XLA-compiled training steps (on a GPU, deterministic training runs op by op instead)
    registry: RegistrySection = RegistrySection()

    @model_validator(mode="after")
    def _widths(self) -> TrainSection:
        unknown = sorted(set(self.inputs) - set(INPUT_KINDS))
        if unknown:
            raise ValueError(f"inputs names {unknown}; the kinds are {list(INPUT_KINDS)}")
        for i, w in enumerate(self.widths):
            if w < 1:
                raise ValueError(f"widths[{i}] = {w}: every hidden layer needs at least one unit")
        if self.log_every > self.epochs:
            raise ValueError(f"log_every ({self.log_every}) must not exceed epochs ({self.epochs})")
        outside = [w for w in self.stack_weights if not 0.0 < w <= 1.0]
        if outside:
            raise ValueError(f"stack_weights {outside}: each is the networks' share of the power, in (0, 1] (at 0 the "
                             "controller would be the baseline alone, with no spread)")
        return self


BASELINES = ("static", "branch", "gp", "model")


class GateSection(_Section):
    """Promotion: the ensemble is significantly better than ``must_beat``, not significantly worse than
    ``not_worse_than`` (paired bootstrap CIs at ``confidence``), and within ``max_floor_ratio`` of the oracle."""

    max_floor_ratio: float = Field(1.5, ge=1)
    confidence: float = Field(0.95, gt=0.5, lt=1)
    resamples: int = Field(9999, ge=99)
    must_beat: list[str] = Field(default_factory=lambda: ["static", "branch", "model"])
    not_worse_than: list[str] = Field(default_factory=lambda: ["gp"])

    @model_validator(mode="after")
    def _known(self) -> GateSection:
        for key in ("must_beat", "not_worse_than"):
            unknown = sorted(set(getattr(self, key)) - set(BASELINES))
            if unknown:
                raise ValueError(f"{key} names {unknown}; the baselines are {list(BASELINES)}")
        return self


class SequenceSection(_Section):
    """Programs of consecutive setpoints run through the runner's planner (``programs: 0`` skips them)."""

    programs: int = Field(3, ge=0, le=50)
    setpoints: int = Field(12, ge=2, le=200)
    seed: int = Field(5, ge=0)


class EvaluateSection(_Section):
    source: Literal["bench", "recorded"] = "bench"  # recorded: score the runs a rig recorded from the plan
    recorded_dir: str = "data/evaluations"  # recorded: <recorded_dir>/<material>/<session>/ (the data contract)
    runs: int = Field(5, ge=2, le=100)
    precondition_s: float = Field(60.0, gt=0)
    seeds: list[int] = Field(default_factory=lambda: [11, 12, 13], min_length=1)  # target draws, pooled
    validation_targets: int = Field(36, ge=0)  # per seed, drawn from the held-out moves
    offgrid_targets: int = Field(12, ge=0)  # per seed, between the trained power levels
    measure: Literal["camera", "model", "direct"] = "model"
    camera_check_targets: int = Field(4, ge=0)  # measured through the camera path too, to check the error model
    # the target draws whose targets also run the learning curve's ensembles (when the model folder holds them:
    # finetune writes models/<m>/curve/); [] skips the curve on the bench
    learning_curve_seeds: list[int] = Field(default_factory=lambda: [11])
    transfer_specimen: int | None = Field(1, ge=0)  # the data's specimen's twin from the same batch (None: skip)
    envelope_margin: float = Field(0.02, ge=0, le=1)
    oracle_tolerance: float = Field(0.002, gt=0, lt=0.1)  # of the trained power range
    gp_restarts: int = Field(2, ge=0)
    model_radii: int = Field(5, ge=0, le=40)  # play operators of the model baseline (besides r = 0)
    model_knots: int = Field(8, ge=1, le=40)  # hinges of its nonlinear map
    sequences: SequenceSection = SequenceSection()
    gate: GateSection = GateSection()
    promote_alias: str = Field("champion", pattern=ALIAS_PATTERN)
    workers: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _distinct_seeds(self) -> EvaluateSection:
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds {self.seeds} repeat a value; each seed is one draw of targets")
        unknown = sorted(set(self.learning_curve_seeds) - set(self.seeds))
        if unknown:
            raise ValueError(f"learning_curve_seeds {unknown} are not among seeds {self.seeds}: the curve runs on "
                             "some of the evaluation's own target draws")
        return self


class DeploySection(_Section):
    registry: RegistrySection = RegistrySection(alias="champion")
    target: str = Field("models/deployed/{material}", min_length=1)
    max_power_w: float | None = Field(None, gt=0)
    max_std_w: float = Field(0.3, gt=0)  # of the calibrated std
    on_uncertain: Literal["blend", "fallback", "refuse"] = "blend"  # a move above max_std_w: the ensemble and the
    #   bundle's branch-aware fallback weighed by their precisions, the fallback alone, or refused (the power before
    #   it stays)


class LearningCurveSection(_Section):
    """Fine-tuned against from-scratch at every fraction × seed (empty ``fractions``: no curve)."""

    fractions: list[float] = Field(default_factory=lambda: [0.1, 0.25, 0.5, 1.0])
    seeds: list[int] = Field(default_factory=lambda: [7, 8, 9], min_length=1)
    members: int = Field(2, ge=2)  # per curve point (a point's spread needs two)
    # per_fraction: every finetune.strategies member is trained at every point, and each fraction keeps the one whose
    # points score lowest on their own inner and out-of-bag moves (pooled over the seeds); candidate: the deployed
    # candidate's
    strategy: Literal["per_fraction", "candidate"] = "per_fraction"
    # the transfer goal's share: fine-tuned on it, no worse than from scratch on all the data (validation and bench);
    # None: finetune.data_fraction. One of the fractions, so that the curve holds both sides of the comparison
    goal_fraction: float | None = None

    @model_validator(mode="after")
    def _fractions(self) -> LearningCurveSection:
        if any(not 0 < f <= 1 for f in self.fractions):
            raise ValueError(f"fractions {self.fractions}: each must lie in (0, 1]")
        if self.goal_fraction is not None and self.fractions and \
                not any(abs(f - self.goal_fraction) < 1e-9 for f in self.fractions):
            raise ValueError(f"goal_fraction {self.goal_fraction} is not one of the fractions {self.fractions}: the "
                             "curve would hold no fine-tuned point to judge the transfer goal on")
        return self


class FinetuneSection(_Section):
    source_material: str = Field("nylon", pattern=NAME_PATTERN)
    source: RegistrySection = RegistrySection(alias="champion")
    registry: RegistrySection = RegistrySection()
    data_fraction: float = Field(0.25, gt=0, le=1)
    min_samples: int = Field(4, ge=1)  # fewer transitions in the fraction: refused
    epochs: int = Field(3000, ge=1)
    learning_rate: float = Field(5e-4, gt=0, le=1)
    lr_decay_epochs: int = Field(2000, ge=1)  # the fine-tuning's own schedule (× train.lr_decay_rate every this many)
    seed: int = Field(7, ge=0)
    # how the source's weights are adapted, each candidate trained and the one with the lowest inner error kept:
    # l2sp (L2 toward the source's weights), frozen (the body kept, the last head_layers refitted), l2 (toward zero)
    strategies: list[Literal["l2sp", "frozen", "l2"]] = Field(default_factory=lambda: ["l2sp", "frozen"],  # type: ignore[arg-type]
                                                               min_length=1)
    head_layers: int = Field(2, ge=1)
    # what the fine-tuned network predicts, each tried with every strategy: source (as the source model does), none
    # (the power), branch (the correction to the branch-aware baseline fitted on this material's fraction)
    priors: list[Literal["source", "none", "branch"]] = Field(default_factory=lambda: ["source"],  # type: ignore[arg-type]
                                                              min_length=1)
    # what every candidate's members are shrunk toward (train.stack's kinds, w of train.stack_weights), one kind or a
    # list: each (strategy, prior) is trained once and stacked with every kind listed, and the candidate is then
    # chosen on the inner and out-of-bag moves. The source's own stack is never carried over
    stack: list[Literal["none", "gp", "branch"]] = Field(default_factory=lambda: ["none"],  # type: ignore[arg-type]
                                                         min_length=1)
    learning_curve: LearningCurveSection = LearningCurveSection()

    @field_validator("stack", mode="before")
    @classmethod
    def _one_kind_is_a_list(cls, value: Any) -> Any:
        return [value] if isinstance(value, str) else value


class TransferReportSection(_Section):
    """The transfer goal: on the new material's bench the fine-tuned controller beats the static baseline by this."""

    baseline_factor: float = Field(2.0, gt=0)


class Params(_Section):
    """The whole ``params.yaml`` for one material (its ``materials.<name>`` section already merged)."""

    bench: BenchSection = BenchSection()
    acquire: AcquireSection = AcquireSection()
    characterize: CharacterizeSection = CharacterizeSection()
    track: TrackSection = TrackSection()
    resample: ResampleSection = ResampleSection()
    denoise: DenoiseSection = DenoiseSection()
    split: SplitSection = SplitSection()
    train: TrainSection = TrainSection()
    evaluate: EvaluateSection = EvaluateSection()
    deploy: DeploySection = DeploySection()
    finetune: FinetuneSection = FinetuneSection()
    transfer_report: TransferReportSection = TransferReportSection()


def _format_errors(source: str, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            lines.append(f"{source}: unknown key '{key}'")
        else:
            lines.append(f"{source}: {key} = {err.get('input')!r}: {err['msg']}")
    return "\n".join(lines)


def for_material(data: dict[str, Any], material: str | None = None, source: str = str(PARAMS_FILE)) -> dict[str, Any]:
    """The stage sections for one material: ``materials.<material>`` merged onto the shared sections.

    ``material`` defaults to ``bench.material``. Every stage runs once per material (``dvc.yaml`` ``foreach``), so
    a material's section only says where it differs (its protocol, its fit bounds).
    """
    materials = data.get("materials") or {}
    if not isinstance(materials, dict):
        raise ConfigError(f"{source}: materials must map material names to section overrides")
    chosen = material or (data.get("bench") or {}).get("material") or "nylon"
    if materials and chosen not in materials:
        raise ConfigError(f"{source}: unknown material '{chosen}' (materials: {', '.join(materials)})")
    override = materials.get(chosen) or {}
    if not isinstance(override, dict):
        raise ConfigError(f"{source}: materials.{chosen} must be a mapping of stage sections")
    merged = deep_merge({k: v for k, v in data.items() if k != "materials"}, override)
    merged["bench"] = {**(merged.get("bench") or {}), "material": chosen}
    return merged


def parse_params(data: Any, source: str = str(PARAMS_FILE), material: str | None = None) -> Params:
    """Validate a parsed ``params.yaml`` mapping, for ``material`` (default: ``bench.material``)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of stage sections, got {type(data).__name__}")
    merged = for_material(data, material, source)
    label = source if material is None else f"{source} (material {merged['bench']['material']})"
    try:
        return Params.model_validate(merged)
    except ValidationError as exc:
        raise ConfigError(_format_errors(label, exc)) from None


def materials(data: dict[str, Any]) -> list[str]:
    """The materials the pipeline runs for: the keys of ``materials`` (the one list; ``dvc.yaml`` iterates it)."""
    return list(data.get("materials") or {}) or [(data.get("bench") or {}).get("material", "nylon")]


def read_params_file(path: str | Path = PARAMS_FILE) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: not found (run stages from the repository root)")
    try:
        return yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None


def load_params(path: str | Path = PARAMS_FILE, material: str | None = None) -> Params:
    """Read and validate ``params.yaml`` (relative to the working directory, as DVC runs stages)."""
    return parse_params(read_params_file(path), str(path), material)


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` merged into a copy of ``base``; mappings merge key by key, anything else replaces."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def profile(name: str, base: Path = PACKAGE_ROOT / PARAMS_FILE) -> dict[str, Any]:
    """The default ``params.yaml`` with the named profile merged on top (validated)."""
    path = PROFILES_DIR / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in PROFILES_DIR.glob("*.yaml")))
        raise ConfigError(f"unknown profile '{name}' (known: {known})")
    merged = deep_merge(yaml.safe_load(base.read_text()) or {}, yaml.safe_load(path.read_text()) or {})
    for material in materials(merged):
        parse_params(merged, f"{path} merged onto {base}", material)
    return merged


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.config", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check", help="validate a params file")
    check.add_argument("path", nargs="?", default=str(PARAMS_FILE))
    prof = sub.add_parser("profile", help="print params.yaml with a profile merged on top")
    prof.add_argument("name")
    args = parser.parse_args(argv)
    try:
        if args.command == "check":
            data = read_params_file(args.path)
            for material in materials(data):
                parse_params(data, args.path, material)
            print(f"{args.path}: ok ({', '.join(materials(data))})")
        else:
            yaml.safe_dump(profile(args.name), sys.stdout, sort_keys=False)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
