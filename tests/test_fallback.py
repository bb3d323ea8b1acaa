"""A move the ensemble is unsure of (calibrated std above ``max_std_w``): the ensemble's power blended with the
bundle's branch-aware fallback by their precisions (``deploy.on_uncertain: blend``), the fallback alone
(``fallback``), or refused; ``--force`` plays the ensemble's own power. The fallback is the evaluation's ``branch``
controller fitted on the same rows, its error measured leaving each pair out, and the evaluation scores what is
sent."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from pipeline.config import EvaluateSection
from pipeline.control.baselines import BranchInverse
from pipeline.control.comparison import accepted_view, score
from pipeline.model.numpy_ensemble import precision_blend
from pipeline.model.training import fallback_curves, fallback_error_w
from pipeline.runner import Bundle, EnsemblePower, MoveRequest, RunnerError, Setpoint, make_plan
from pipeline.runner.planning import format_plan

TAU = {"powers": [[0, 0, 0, 0, 0]], "mean": [0.0], "scale": [1.0], "coef_log_tau": [0.0],
       "intercept_log_tau": math.log(8.0), "coef_delay": [0.0], "intercept_delay": 1.0, "tau_range_s": [0.1, 200.0],
       "max_delay_s": 5.0}
CURVES = {"kind": "branch", "prior_heating_p": [0.0, 2.0, 4.0], "prior_heating_d": [0.0, 3.0, 6.0],
          "prior_cooling_p": [0.0, 2.0, 4.0], "prior_cooling_d": [0.0, 4.0, 8.0]}


def _bundle(on_uncertain: str | None = "fallback", max_power_w: float = 4.0) -> Bundle:
    manifest = {"material": "nylon", "registered_model": "controller-nylon", "registered_version": "1",
                "max_power_w": max_power_w, "max_std_w": 0.3}
    if on_uncertain is not None:
        manifest["on_uncertain"] = on_uncertain
    envelope = {"displacement_mm": [0.0, 8.0], "power_w": [0.0, 4.0], "duration_s": [20.0, 40.0], "points": 20,
                "fallback": CURVES}
    return Bundle(Path("."), manifest, None, TAU, envelope)


class Unsure(EnsemblePower):
    """The deployed ensemble's planner interface (its fallback from the envelope), with powers it is told: sure of
    every target below ``unsure_from_mm``, unsure (std 0.5 W) from there."""

    def __init__(self, envelope: dict, unsure_from_mm: float = 5.0) -> None:
        super().__init__(None, envelope)
        self.unsure_from_mm = unsure_from_mm

    def power(self, request: MoveRequest) -> tuple[float, float]:
        return 2.5, 0.5 if request.df_mm >= self.unsure_from_mm else 0.05


def test_an_unsure_move_is_played_by_the_fallback_and_the_plan_says_so() -> None:
    bundle = _bundle()
    model = Unsure(bundle.envelope)
    steps = make_plan(bundle, [Setpoint(3.0, 30.0), Setpoint(6.0, 30.0), Setpoint(2.0, 30.0)], 0.0,
                      power_model=model)  # strict: nothing refused, nothing raised
    sure, unsure, back = steps
    assert not sure.fallback and sure.power_w == 2.5
    # heating to 6 mm on the heating curve (0 → 6 mm over 0 → 4 W): 4 W, the ensemble's 2.5 W is not sent
    assert unsure.fallback and unsure.power_w == pytest.approx(4.0) and unsure.power_mean_w == 2.5
    assert not unsure.refusals and not unsure.clamped
    assert any("branch-aware fallback's 4.000 W is sent instead" in n for n in unsure.notes)
    assert back.request is not None and back.request.history[-1] == (pytest.approx(4.0), 30.0)  # what was applied
    assert "fallback" in format_plan(bundle, steps).splitlines()[3]


def test_blend_weighs_the_ensemble_and_the_fallback_by_their_precisions() -> None:
    bundle = _bundle(on_uncertain="blend")
    envelope = {**bundle.envelope, "fallback": {**CURVES, "error_w": 0.3}}
    step = make_plan(bundle, [Setpoint(6.0, 30.0)], 0.0, power_model=Unsure(envelope))[0]
    # the ensemble says 2.5 ± 0.5 W, the fallback 4.0 W with a 0.3 W error: w = 0.09 / (0.09 + 0.25) on the ensemble
    weight = 0.09 / 0.34
    assert step.fallback and step.power_w == pytest.approx(weight * 2.5 + (1 - weight) * 4.0)  # 3.603 W
    assert any("blended with the branch-aware fallback's 4.000 W" in n and "weight 0.26" in n for n in step.notes)
    sure = make_plan(bundle, [Setpoint(3.0, 30.0)], 0.0, power_model=Unsure(envelope))[0]
    assert not sure.fallback and sure.power_w == 2.5  # a move within the bound is the ensemble's alone


def test_blend_without_the_fallbacks_error_sends_the_fallback_and_says_why() -> None:
    bundle = _bundle(on_uncertain="blend")  # CURVES carry no error_w (a bundle trained before blend existed)
    step = make_plan(bundle, [Setpoint(6.0, 30.0)], 0.0, power_model=Unsure(bundle.envelope))[0]
    assert step.fallback and step.power_w == pytest.approx(4.0)
    assert any("carries no fallback error to blend with" in n for n in step.notes)


def test_precision_blend_known_answers() -> None:
    assert precision_blend(1.0, 0.0, 3.0, 0.2) == (1.0, 1.0)  # a certain ensemble keeps its power
    assert precision_blend(1.0, 0.2, 3.0, 0.2) == pytest.approx((2.0, 0.5))  # equal precisions: the midpoint
    power, weight = precision_blend(1.0, 0.4, 3.0, 0.2)
    assert weight == pytest.approx(0.2) and power == pytest.approx(2.6)
    assert precision_blend(1.0, 0.0, 3.0, 0.0) == (1.0, 1.0)  # both exact: no division by zero


def _pairs_context(noise: float = 0.0) -> pd.DataFrame:
    """Heating moves from 0 and 0.5 W to 1–4 W, cooling from 5 and 4.5 W to 0–3 W: every level reached by two
    pairs, on lines (df = 1.8 P, + 0.6 mm on cooling) up to ``noise`` mm."""
    rows = [("heating", p0, p) for p0 in (0.0, 0.5) for p in (1.0, 2.0, 3.0, 4.0)]
    rows += [("cooling", p0, p) for p0 in (5.0, 4.5) for p in (0.0, 1.0, 2.0, 3.0)]
    context = pd.DataFrame(rows * 2, columns=["direction", "p_from_w", "target_power_w"])  # two dwells of each
    context["di_mm"] = 1.8 * context.p_from_w
    context["df_mm"] = 1.8 * context.target_power_w + np.where(context.direction == "cooling", 0.6, 0.0) \
        + np.random.default_rng(5).normal(0, noise, len(context))
    return context


def test_the_fallbacks_error_is_the_branch_baselines_on_pairs_it_never_saw() -> None:
    assert fallback_error_w(_pairs_context()) == pytest.approx(0.0, abs=1e-12)  # every level still known
    context = _pairs_context(noise=0.1)
    pairs = context.p_from_w.astype(str) + ">" + context.target_power_w.astype(str)
    errors = []
    for pair in pairs.unique():
        branch = BranchInverse().fit(context[pairs != pair])
        for row in context[pairs == pair].itertuples():
            request = MoveRequest(1, row.di_mm, row.df_mm, 30.0, 30.0, "rest", np.zeros((20, 2)))
            errors.append(branch.power(request)[0] - row.target_power_w)
    expected = float(np.sqrt(np.mean(np.square(errors))))
    assert expected > 0.01 and fallback_error_w(context) == pytest.approx(expected, rel=1e-9)
    curves = fallback_curves(SimpleNamespace(context=context))  # type: ignore[arg-type]
    assert curves is not None and curves["error_w"] == pytest.approx(expected, rel=1e-9)
    lone = context[(context.target_power_w == 2.0) & context.p_from_w.isin([0.0, 5.0])]
    assert fallback_error_w(lone) is None  # one pair per direction: none can be left out


def test_the_fallback_power_is_clamped_to_the_bundles_maximum() -> None:
    bundle = _bundle(max_power_w=3.0)
    step = make_plan(bundle, [Setpoint(6.0, 30.0)], 0.0, power_model=Unsure(bundle.envelope))[0]
    assert step.fallback and step.power_w == 3.0


@pytest.mark.parametrize("policy", ["refuse", None])  # None: a bundle deployed before fallbacks existed
def test_the_refuse_policy_refuses_the_unsure_move_and_holds_the_power_before_it(policy: str | None) -> None:
    bundle = _bundle(on_uncertain=policy)
    setpoints = [Setpoint(3.0, 30.0), Setpoint(6.0, 30.0), Setpoint(2.0, 30.0)]
    with pytest.raises(RunnerError, match="move 2: ensemble std 0.500 W exceeds --max-std-w 0.300 W"):
        make_plan(bundle, setpoints, 0.0, power_model=Unsure(bundle.envelope))
    steps = make_plan(bundle, setpoints, 0.0, power_model=Unsure(bundle.envelope), strict=False)
    assert steps[1].refusals and not steps[1].fallback
    assert steps[2].request is not None and steps[2].request.history[-1][0] == 2.5  # move 1's power stayed on


def test_the_runners_option_overrides_the_bundle_and_force_plays_the_ensemble() -> None:
    bundle = _bundle()
    model = Unsure(bundle.envelope)
    refused = make_plan(bundle, [Setpoint(6.0, 30.0)], 0.0, power_model=model, strict=False, on_uncertain="refuse")
    assert refused[0].refusals
    forced = make_plan(bundle, [Setpoint(6.0, 30.0)], 0.0, power_model=model, force=True)[0]
    assert not forced.fallback and forced.power_w == 2.5 and any("members disagree" in n for n in forced.notes)


class Broken(EnsemblePower):
    """A controller whose power or std is not a number (NaN passes every comparison as False)."""

    def __init__(self, envelope: dict, answer: tuple[float, float]) -> None:
        super().__init__(None, envelope)
        self.answer = answer

    def power(self, request: MoveRequest) -> tuple[float, float]:
        return self.answer


@pytest.mark.parametrize("answer", [(math.nan, 0.05), (2.5, math.nan), (math.inf, 0.05)])
def test_a_non_finite_power_is_refused_and_nothing_is_sent(answer: tuple[float, float]) -> None:
    bundle = _bundle()
    setpoints = [Setpoint(3.0, 30.0), Setpoint(6.0, 30.0)]
    with pytest.raises(RunnerError, match="move 1: .*non-finite power"):
        make_plan(bundle, setpoints, 0.0, power_model=Broken(bundle.envelope, answer))
    for force in (False, True):  # not even a forced plan sends it
        steps = make_plan(bundle, setpoints, 0.0, power_model=Broken(bundle.envelope, answer), strict=False,
                          force=force)
        assert all(s.refusals and s.power_w == 0.0 and not s.fallback for s in steps)
        assert steps[1].request is not None and steps[1].request.history[-1][0] == 0.0  # the output stayed at 0


def test_a_controller_without_a_fallback_is_refused() -> None:
    bundle = _bundle()
    envelope = {k: v for k, v in bundle.envelope.items() if k != "fallback"}
    steps = make_plan(bundle, [Setpoint(6.0, 30.0)], 0.0, power_model=Unsure(envelope), strict=False)
    assert steps[0].refusals and not steps[0].fallback


def test_the_fallback_is_the_branch_baseline_fitted_on_the_same_rows() -> None:
    rng = np.random.default_rng(3)
    n = 40
    context = pd.DataFrame({"direction": np.where(np.arange(n) % 2, "heating", "cooling"),
                            "target_power_w": rng.choice([0.0, 1.0, 2.0, 3.0, 4.0], n),
                            "p_from_w": rng.choice([0.0, 2.0, 4.0], n), "di_mm": rng.uniform(0, 8, n)})
    context["df_mm"] = 1.8 * context.target_power_w + np.where(context.direction == "cooling", 0.6, 0.0) \
        + rng.normal(0, 0.05, n)
    curves = fallback_curves(SimpleNamespace(context=context))  # type: ignore[arg-type]
    assert curves is not None and curves["kind"] == "branch"
    model = EnsemblePower(None, {"fallback": curves})
    branch = BranchInverse().fit(context)
    for di, df in [(1.0, 5.0), (6.0, 2.0), (0.5, 7.5), (7.0, 0.2)]:
        request = MoveRequest(1, di, df, 30.0, 30.0, "rest", np.zeros((20, 2)))
        assert model.fallback_power(request) == pytest.approx(branch.power(request)[0], abs=1e-12)
    one_way = context[context.direction == "heating"]
    assert fallback_curves(SimpleNamespace(context=one_way)) is None  # type: ignore[arg-type]
    assert EnsemblePower(None, {}).fallback_power(request) is None


def _result(ensemble: float, branch: float, fallback: bool) -> dict:
    row = {"ensemble_error_mm": ensemble, "ensemble_refused": False, "ensemble_fallback": fallback,
           "ensemble_clamped": False}
    for c, e in (("static", ensemble + 0.3), ("branch", branch), ("gp", ensemble + 0.1), ("model", ensemble + 0.2),
                 ("oracle", 0.5 * ensemble)):
        row.update({f"{c}_error_mm": e, f"{c}_refused": False, f"{c}_clamped": False})
    return row


def test_the_evaluation_counts_fallback_targets_and_keeps_them_out_of_the_accepted_view() -> None:
    cfg = EvaluateSection(gate={"resamples": 999})
    # 12 targets the ensemble plays itself, 3 its fallback plays (scored as the branch controller scores them)
    results = [_result(0.1 + 0.01 * k, 0.3, False) for k in range(12)] + [_result(0.4, 0.4, True) for _ in range(3)]
    scored = score(results, cfg)
    assert scored["fallback"] == 3 and scored["refused"] == 0 and scored["targets"] == 15
    view = accepted_view(results, cfg)
    assert view["targets"] == 12 and view["fallback_targets"] == 3 and view["refused_targets"] == 0
    played = np.array([r["ensemble_error_mm"] for r in results[:12]])
    assert view["rmse_mm"] == pytest.approx(float(np.sqrt(np.mean(played ** 2))), abs=1e-5)
