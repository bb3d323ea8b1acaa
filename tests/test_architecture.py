"""The layout's promises: one definition of each path and file list, materials as plugins, errors that keep their
tracebacks, stale temporaries cleared, stage commands that find the project's interpreter."""

from __future__ import annotations

import ast
import functools
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, cli, ws

from pipeline.config import deep_merge, parse_params
from pipeline.errors import PipelineError
from pipeline.io import atomic_dir, clear_stale_temporaries
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage


def _dvc_stages() -> dict[str, dict]:
    """dvc.yaml's stages with ``foreach`` expanded over params.yaml's materials, as DVC does."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    materials = yaml.safe_load((REPO / "params.yaml").read_text())["materials"]
    out = {}
    for name, stage in stages.items():
        if "foreach" in stage:
            assert stage["foreach"] == "${materials}", f"{name} must iterate over params.yaml's materials"
            for material in materials:
                text = yaml.safe_dump(stage["do"]).replace("${key}", material)
                out[f"{name}@{material}"] = yaml.safe_load(text)
        else:
            out[name] = stage
    return out


def _declared(stage: dict) -> set[str]:
    entries = (stage.get("outs") or []) + (stage.get("metrics") or [])
    return {next(iter(e)) if isinstance(e, dict) else e for e in entries}


def test_dvc_yaml_declares_the_paths_the_stages_derive() -> None:
    for name, stage in _dvc_stages().items():
        base = name.partition("@")[0]
        if base == "transfer_report":
            assert _declared(stage) == {ws(Path("."), "nitinol").relative(ws(Path("."), "nitinol").transfer_report)}
            continue
        match = re.search(r"--material (\w+)", stage["cmd"])
        assert match, name
        paths = MaterialPaths(match.group(1), Path("."))
        assert _declared(stage) == {paths.relative(p) for p in paths.stage_io(base)["outs"]}, name
        assert stage["cmd"].startswith(f"bin/stage {base} "), name


def test_only_the_headline_summaries_are_dvc_metrics() -> None:
    metrics = {m for stage in _dvc_stages().values() for e in stage.get("metrics") or [] for m in e}
    materials = yaml.safe_load((REPO / "params.yaml").read_text())["materials"]
    assert metrics == {f"metrics/{m}.json" for m in materials}


def test_an_expected_error_is_one_line_and_a_bug_keeps_its_traceback(workspace: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    (workspace / "params.yaml").write_text("{}\n")

    def refuses(params, paths, args) -> None:
        raise PipelineError("the input is bad, here is why")

    assert run_stage("probe", "probe", refuses, cli(workspace)) == 2
    err = capsys.readouterr().err
    assert "probe: error: the input is bad, here is why" in err and "nothing was written" in err

    def buggy(params, paths, args) -> None:
        raise ValueError("operands could not be broadcast together")  # what numpy says on a real bug

    with pytest.raises(ValueError, match="could not be broadcast"):
        run_stage("probe", "probe", buggy, cli(workspace))


def test_a_killed_writer_leaves_a_temporary_folder_that_the_next_run_clears(workspace: Path) -> None:
    target = workspace / "data/interim/nylon/track"
    code = ("import sys, time; sys.path.insert(0, sys.argv[2]); from pathlib import Path; "
            "from pipeline.io import atomic_dir\n"
            "with atomic_dir(Path(sys.argv[1])) as tmp:\n"
            "    (tmp / 'half.parquet').write_text('half'); print('ready', flush=True); time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-c", code, str(target), str(REPO)], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    os.kill(child.pid, signal.SIGKILL)  # kill -9: no finally, no clean-up
    child.wait(timeout=10)
    stale = [p for p in target.parent.iterdir() if p.name.startswith(".track.")]
    assert len(stale) == 1 and stale[0].is_dir() and str(child.pid) in stale[0].name
    other = target.parent / ".track.json.123.keep.tmp"  # another target's temporary: not ours to remove
    other.write_text("")
    live = target.parent / f".track.{os.getpid()}.abc.tmp"  # a live writer's: kept
    live.mkdir()
    with atomic_dir(target) as tmp:
        (tmp / "good.parquet").write_text("good")
    assert not stale[0].exists() and other.exists() and live.exists()
    assert (target / "good.parquet").read_text() == "good"
    live.rmdir()
    assert clear_stale_temporaries(target) == []


def test_a_new_material_is_one_module_and_one_params_section(tiny_params_dict: dict, workspace: Path) -> None:
    """The toy material (tests/plugins/toy_material.py) runs from acquire to denoise with no other change."""
    from pipeline.stages.acquire import acquire
    from pipeline.stages.denoise import denoise
    from pipeline.stages.resample import resample_all
    from pipeline.stages.track import track

    sys.path.insert(0, str(REPO / "tests" / "plugins"))  # spawned workers inherit sys.path
    try:
        data = deep_merge(tiny_params_dict, {"materials": {"toy": {
            "bench": {"plugin": "toy_material"},
            "acquire": {"levels_w": {"min": 0.0, "max": 0.6, "step": 0.3}, "dwells_s": [12, 16], "precondition_s": 10},
            "denoise": {"max_delay_s": 1.0}}}})
        params = parse_params(data, material="toy")
        paths = ws(workspace, "toy")
        assert acquire(params, paths, show_progress=False)["sessions"] == 2
        assert track(params, paths, show_progress=False)["lost"] == 0
        resample_all(params, paths)
        metrics = denoise(params, paths)
    finally:
        sys.path.remove(str(REPO / "tests" / "plugins"))
    assert metrics["material"] == "toy" and metrics["transitions"] == 12 and metrics["rejected"] == 0
    assert (paths.denoise / "segments.parquet").is_file()


def test_stage_launcher_finds_the_project_interpreter_from_a_bare_shell(tmp_path: Path) -> None:
    """``bin/stage`` runs with the project's interpreter though PATH holds only the system's (a fresh shell)."""
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    if not (REPO / ".venv" / "bin" / "python").exists():
        env["VIRTUAL_ENV"] = str(Path(sys.executable).parents[1])  # CI without a .venv: the running environment
    start = time.monotonic()
    done = subprocess.run(["sh", str(REPO / "bin" / "stage"), "split", "--help"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "python -m pipeline.stages.split" in done.stdout and time.monotonic() - start < 30
    missing = subprocess.run(["sh", str(REPO / "bin" / "stage")], cwd=tmp_path, env=env, capture_output=True,
                             text=True, timeout=60)
    assert missing.returncode == 2 and "usage: bin/stage" in missing.stderr


def test_the_summary_takes_each_headline_from_the_report_that_has_it(workspace: Path) -> None:
    import json

    from pipeline.stages.summary import summarize

    nylon, nitinol = ws(workspace, "nylon"), ws(workspace, "nitinol")
    for paths, stage, report in ((nylon, "train", {"val_rmse_w": 0.0421234, "train_seconds": 99.5}),
                                 (nitinol, "finetune", {"finetune_val_rmse_w": 0.02, "variants": {"finetune": {
                                     "seconds": 30.0}}})):
        paths.metrics(stage).parent.mkdir(parents=True, exist_ok=True)
        paths.metrics(stage).write_text(json.dumps(report))
        paths.metrics("evaluate").write_text(json.dumps({"rmse_mm": 0.07, "gate_passed": True, "stroke_mm": 7.0}))
    assert summarize(nylon) == {"val_rmse_w": 0.0421, "rmse_mm": 0.07, "gate": True, "stroke_mm": 7.0,
                                "train_s": 99.5}
    assert summarize(nitinol)["val_rmse_w"] == 0.02 and summarize(nitinol)["train_s"] == 30.0
    with pytest.raises(PipelineError, match="no stage reports"):
        summarize(ws(workspace, "toy"))


def test_the_evaluation_runs_the_bench_only_through_the_virtual_rig() -> None:
    """#16: what is evaluated is what the runner does. No evaluation module imports the simulator; its runs go
    through the runner's executor on the sim driver (``pipeline.control.virtual_rig``)."""
    modules = [*sorted((REPO / "pipeline" / "control").glob("*.py")), REPO / "pipeline" / "stages" / "evaluate.py"]
    for path in modules:
        tree = ast.parse(path.read_text())
        imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
        imported |= {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
        assert "pipeline.bench.simulate" not in imported, path.name
        names = {a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) for a in node.names}
        assert "simulate" not in names, path.name
    rig = (REPO / "pipeline" / "control" / "virtual_rig.py").read_text()
    assert "from pipeline.runner.execution import Hold, execute" in rig


# Modules a stage imports that cannot change what it writes, so that dvc.yaml need not list them (a change to
# them re-running the stage would re-run the pipeline for nothing). Each says why; so do packages' __init__ files
# that hold only a docstring (found by _runs_nothing).
_RESULT_FREE_MODULES = {
    "pipeline/__init__.py": "the package's docstring and version string",
    "pipeline/errors.py": "the base exception type",
    "pipeline/paths.py": "where outputs go, held in step with dvc.yaml by "
                         "test_dvc_yaml_declares_the_paths_the_stages_derive",
}
# Imports of constant names only: (importer, module) -> the names it may take without the module becoming a dep.
_NAMES_ONLY_IMPORTS = {
    ("pipeline/config.py", "pipeline.model.numpy_ensemble"): {"INPUT_KINDS"},  # validates model.inputs' names
}


@functools.cache
def _tree(path: Path) -> ast.Module:
    """A module's syntax tree, parsed once for every stage and test that follows it."""
    return ast.parse(path.read_text())


def _module_file(module: str) -> Path | None:
    path = REPO / Path(*module.split("."))
    if (path / "__init__.py").exists():
        return path / "__init__.py"
    return path.with_suffix(".py") if path.with_suffix(".py").exists() else None


def _imported_files(path: Path) -> set[Path]:
    """The project's files that importing ``path`` executes: its absolute and relative imports of ``pipeline``
    modules (lazy ones in functions too), each with the packages above it, whose ``__init__`` runs first."""
    rel = path.relative_to(REPO).as_posix()
    package = path.relative_to(REPO).parent.parts
    modules: set[str] = set()
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            modules |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[: len(package) - node.level + 1]) if node.level else ""
            module = ".".join(p for p in (base, node.module or "") if p)
            names = {a.name for a in node.names}
            if names <= _NAMES_ONLY_IMPORTS.get((rel, module), set()):
                continue
            modules.add(module)
            modules |= {f"{module}.{name}" for name in names}  # `from pkg import submodule`
    files = set()
    for module in modules:
        parts = module.split(".")
        if parts[0] != "pipeline":
            continue
        files |= {f for i in range(1, len(parts) + 1) if (f := _module_file(".".join(parts[:i])))}
    return files


def _runs_nothing(path: Path) -> bool:
    return all(isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) for node in _tree(path).body)


@functools.cache
def _stage_code(stage: str) -> frozenset[str]:
    """The files of ``pipeline`` that DVC stage ``stage`` (``evaluate@nylon`` or ``train``) runs: its module and the
    transitive closure of its imports, but for files that run nothing."""
    seen: set[Path] = set()
    todo = [REPO / "pipeline" / "stages" / f"{stage.partition('@')[0]}.py"]
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo += _imported_files(path) - seen
    return frozenset(p.relative_to(REPO).as_posix() for p in seen if not _runs_nothing(p))


def test_every_stage_depends_on_the_code_it_runs() -> None:
    """A stage re-runs when any module it imports changes: its dvc.yaml deps (files, or folders above them) cover
    the transitive closure of its ``pipeline`` imports, but for modules that cannot change its outputs."""
    for name, stage in _dvc_stages().items():
        deps = [d.rstrip("/") for d in stage.get("deps", []) if d.startswith("pipeline")]
        missing = sorted(f for f in _stage_code(name) - set(_RESULT_FREE_MODULES)
                         if not any(f == d or f.startswith(d + "/") for d in deps))
        assert not missing, f"dvc.yaml: stage {name} runs {missing} but does not depend on them"
    for (importer, module), names in _NAMES_ONLY_IMPORTS.items():  # each exemption still names a real import
        assert f"from {module} import {', '.join(sorted(names))}" in (REPO / importer).read_text(), importer


def _params_read(path: Path) -> set[tuple[str, str | None]]:
    """The (section, field) pairs a module reads off a whole ``params`` (``params.<section>[.<field>]``, also as an
    attribute: ``exp.params.<section>``); a section handed on whole reads as (section, None)."""
    from pipeline.config import Params

    sections = set(Params.model_fields)
    read: set[tuple[str, str | None]] = set()
    parents: dict[ast.AST, ast.AST] = {}
    tree = _tree(path)
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parents[child] = node
    for node in ast.walk(tree):
        owner = node.value if isinstance(node, ast.Attribute) else None  # `params.x` or `<something>.params.x`
        named_params = (isinstance(owner, ast.Name) and owner.id == "params") or \
            (isinstance(owner, ast.Attribute) and owner.attr == "params")
        if isinstance(node, ast.Attribute) and named_params and node.attr in sections:
            parent = parents.get(node)
            field = parent.attr if isinstance(parent, ast.Attribute) and parent.value is node else None
            read.add((node.attr, field))
    return read


def test_every_stage_declares_the_params_its_code_reads() -> None:
    """A stage re-runs when a knob it reads changes: every ``params.<section>[.<field>]`` in the code it runs is
    covered by its dvc.yaml params (the section, or that field). ``bench.material`` is the stage's ``--material``."""
    for name, stage in _dvc_stages().items():
        declared = {p for p in stage.get("params", []) if isinstance(p, str)}
        read = {pair for module in _stage_code(name) for pair in _params_read(REPO / module)}
        missing = sorted(f"{section}.{field}" if field else section for section, field in read - {("bench", "material")}
                         if section not in declared and f"{section}.{field}" not in declared)
        assert not missing, f"dvc.yaml: stage {name} reads params {missing} but does not declare them"


def test_every_declared_dependency_is_pinned_by_the_lock_within_its_range() -> None:
    """`make install` constrains every package to requirements.lock, which is what makes a fresh machine's `dvc repro`
    reproduce dvc.lock: a dependency added to pyproject.toml without refreshing the lock (`make lock`) would install
    unpinned, and one pinned outside its declared range would not install at all."""
    import tomllib

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = [Requirement(r) for r in project["dependencies"]]
    declared += [Requirement(r) for extra in project["optional-dependencies"].values() for r in extra]
    pins = {}
    for line in (REPO / "requirements.lock").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version, f"requirements.lock: {line!r} is not an exact pin"
            pins[canonicalize_name(name)] = version.strip()
    for req in declared:
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is declared in pyproject.toml but not pinned in requirements.lock (make lock)"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"requirements.lock pins {req.name}=={pins[name]}, outside pyproject.toml's {req.specifier}"
