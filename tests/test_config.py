"""params.yaml validation: errors name the key and the value."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pipeline.bench import BenchError, build_bench
from pipeline.config import ConfigError, load_params, parse_params, profile
from pipeline.experiment import tracking_uri

REPO = Path(__file__).resolve().parents[1]


def test_the_committed_params_file_is_valid_and_holds_the_paper_defaults() -> None:
    params = load_params(REPO / "params.yaml")
    assert params.acquire.dwells_s == [20, 30, 40]
    assert (params.acquire.levels_w.min, params.acquire.levels_w.max, params.acquire.levels_w.step) == (0, 4, 0.4)


@pytest.mark.parametrize(("section", "message"), [
    ({"acquire": {"log_rate_hz": -5}}, "acquire.log_rate_hz = -5: Input should be greater than 0"),
    ({"acquire": {"dwells_s": [20, "long"]}}, "acquire.dwells_s.1 = 'long'"),
    ({"acquire": {"source": "camera"}}, "acquire.source = 'camera'"),
    ({"acquire": {"levels_w": {"min": 3, "max": 1}}}, "max (1.0) must be above min (3.0)"),
    ({"acquire": {"dwelss_s": [20]}}, "unknown key 'acquire.dwelss_s'"),
    ({"acquire": {"session_transitions": -1}}, "acquire.session_transitions = -1: Input should be greater than"),
    ({"acquire": {"session_transitions": 5.5}}, "acquire.session_transitions = 5.5"),
    ({"characterize": {"cycle": {"cycles": 0}}}, "characterize.cycle.cycles = 0"),
    ({"train": {"xla": "sometimes"}}, "train.xla = 'sometimes'"),
])
def test_bad_values_are_reported_with_key_and_value(section: dict, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_params(section)
    assert message in str(err.value)


def test_malformed_yaml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "params.yaml"
    bad.write_text("acquire: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_params(tmp_path / "nope.yaml")


def test_tiny_profile_merges_onto_defaults() -> None:
    merged = profile("tiny")
    params = parse_params(merged)
    assert params.acquire.levels_w.step == 1.0
    assert params.acquire.seed == load_params(REPO / "params.yaml").acquire.seed  # untouched keys kept
    with pytest.raises(ConfigError, match="unknown profile 'huge'"):
        profile("huge")


def test_bench_overrides_are_applied_and_unknown_keys_named() -> None:
    actuator, camera = build_bench("nylon", {"strain.hysteresis_width_k": 3}, {"read_noise_dn": 0.5})
    assert actuator.strain.hysteresis_width_k == 3.0 and camera.read_noise_dn == 0.5
    with pytest.raises(BenchError, match="unknown bench parameter 'strain.hysteresis'"):
        build_bench("nylon", {"strain.hysteresis": 3})
    with pytest.raises(BenchError, match="expected a float"):
        build_bench("nylon", {"thermal.emissivity": "shiny"})
    with pytest.raises(BenchError, match="unknown material 'steel'"):
        build_bench("steel")


def test_tracking_uri_prefers_environment_then_dvc_root(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    assert tracking_uri() == "http://127.0.0.1:5000"
    monkeypatch.delenv("MLFLOW_TRACKING_URI")
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    assert tracking_uri() == f"sqlite:///{tmp_path.resolve() / 'mlflow.db'}"
    monkeypatch.delenv("DVC_ROOT")
    assert tracking_uri() == f"sqlite:///{REPO / 'mlflow.db'}"


def test_config_cli_reports_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pipeline.config import main

    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"acquire": {"workers": -1}}))
    assert main(["check", str(path)]) == 2
    assert "acquire.workers = -1" in capsys.readouterr().err


def test_bench_parameter_page_is_in_step_with_the_code() -> None:
    from pipeline.bench.__main__ import parameter_table

    assert parameter_table() in (REPO / "docs/bench.md").read_text()


@pytest.mark.parametrize(("section", "needle"), [
    ({"train": {"inputs": ["trajectory"]}}, "inputs names ['trajectory']; the kinds are"),
    ({"train": {"inputs": []}}, "train.inputs"),
    ({"train": {"loss": "mm"}}, "train.loss"),
    ({"train": {"sensitivity": "end"}}, "train.sensitivity"),
    ({"finetune": {"strategies": ["l1"]}}, "finetune.strategies"),
    ({"finetune": {"learning_curve": {"fractions": [0.0, 0.5]}}}, "each must lie in (0, 1]"),
    ({"finetune": {"learning_curve": {"fractions": [0.5, 1.0], "goal_fraction": 0.25}}},
     "goal_fraction 0.25 is not one of the fractions"),
    ({"finetune": {"stack": ["branch", "median"]}}, "finetune.stack.1"),
])
def test_the_new_model_choices_are_refused_clearly(section: dict, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_params(section)
    assert str(err.value).startswith("params.yaml: ") and needle in str(err.value)  # names the file and the key


def test_one_finetune_stack_kind_is_a_list_of_one() -> None:
    assert parse_params({"finetune": {"stack": "gp"}}).finetune.stack == ["gp"]
    assert parse_params({"finetune": {"stack": ["branch", "gp"]}}).finetune.stack == ["branch", "gp"]
