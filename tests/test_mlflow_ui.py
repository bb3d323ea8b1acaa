"""The MLflow UI in a real browser (Debian's Chromium through Playwright): the train stage's run with its twenty
member runs, and the registered controller with its alias, as a user sees them after `dvc repro`.

It reads the train stage's own run on the tiny profile (:func:`conftest.tiny_trained`, logged to the worker's
store), in a copy of that store holding only this run, so nothing else in it can stand in for the run looked for."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "test-artifacts"  # the screenshots, kept after the run (git-ignored)


def _store_with_only(run_id: str, tmp_path: Path) -> str:
    """A copy of the worker's SQLite store where every run of ``run_id``'s experiment but it and its children is
    deleted (the UI hides deleted runs): other tests' train runs carry the same name."""
    import mlflow

    source = os.environ["MLFLOW_TRACKING_URI"].removeprefix("sqlite:///")
    shutil.copy2(source, tmp_path / "mlflow.db")
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = mlflow.MlflowClient(store, registry_uri=store)
    experiment = client.get_run(run_id).info.experiment_id
    for run in client.search_runs([experiment], max_results=5000):
        if run.info.run_id != run_id and run.data.tags.get("mlflow.parentRunId") != run_id:
            client.delete_run(run.info.run_id)
    return store


def test_mlflow_ui_shows_the_ensemble_and_the_champion_in_a_real_browser(tiny_trained: Path, tmp_path: Path) -> None:
    import mlflow
    from servers import mlflow_server

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium; .ci/run does)")
    playwright = pytest.importorskip("playwright.sync_api")
    meta = json.loads((tiny_trained / "models/nylon/metadata.json").read_text())
    store = _store_with_only(meta["mlflow_run_id"], tmp_path)
    client = mlflow.MlflowClient(store, registry_uri=store)  # not the registry a stage set process-wide
    parent = client.get_run(meta["mlflow_run_id"])
    assert parent.data.tags["role"] == "ensemble" and parent.data.tags["stage"] == "train"
    version = meta["registered_version"]
    # the tiny model is not meant to pass the gate: promote it as a passed gate would, to see the alias shown
    client.set_registered_model_alias(meta["registered_model"], "champion", str(version))
    ARTIFACTS.mkdir(exist_ok=True)
    with mlflow_server(store, tmp_path / "ui", ui_only=True) as url, playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run", "--disable-quic"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1400})
            page.goto(f"{url}/#/experiments/{parent.info.experiment_id}/runs")
            page.wait_for_selector(f"text={parent.info.run_name}", timeout=90_000)
            row = page.locator("[role=row]", has_text=parent.info.run_name).first
            row.locator("button[data-component-id*='runnamecellrenderer']").click()  # expand its child runs
            page.wait_for_selector("text=member-00", timeout=30_000)
            members = page.get_by_text(re.compile(r"^member-\d{2}$"))
            # the grid renders its child rows in batches: wait (up to 30 s) until all twenty are there
            playwright.expect(members).to_have_count(20, timeout=30_000)
            page.screenshot(path=str(ARTIFACTS / "mlflow-ui-runs.png"), full_page=True)
            page.goto(f"{url}/#/models/{meta['registered_model']}")
            page.wait_for_selector(f"text=Version {version}", timeout=60_000)
            version_row = page.locator("tr, [role=row]", has_text=f"Version {version}").first
            assert "champion" in version_row.inner_text()
            page.screenshot(path=str(ARTIFACTS / "mlflow-ui-model.png"), full_page=True)
        finally:
            browser.close()
