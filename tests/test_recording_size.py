"""benchmarks/recording_size.py gives a larger recording the reference's split, pair by pair: no move of a pair the
reference holds out may reach the larger model's training set, or its evaluation would judge moves it learned; and
it refuses a larger recording that is not the reference's own plus more."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture()
def recording_size():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import recording_size as module
        yield module
    finally:
        sys.path.remove(str(BENCHMARKS))


def move(sample_id: str, p_from: float, p_to: float, fold: str, di: float = 1.0) -> dict:
    return {"sample_id": sample_id, "p_from_w": p_from, "target_power_w": p_to, "di_mm": di, "df_mm": 2.0,
            "tau_s": 9.0, "fold": fold}


def write(root: Path, name: str, rows: list[dict]) -> None:
    folder = root / "data/processed/nylon/dataset"
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_parquet(folder / f"{name}.parquet", index=False)


@pytest.fixture()
def workspaces(tmp_path: Path) -> tuple[Path, Path]:
    ref, big = tmp_path / "ref", tmp_path / "big"
    write(ref, "train", [move("a/0", 0.0, 0.4, "fit"), move("a/1", 0.4, 0.8, "inner")])
    write(ref, "val", [move("a/2", 0.8, 0.0, "val")])
    # the larger recording's own split drew other pairs: the reference's validation pair is in its training set
    # (its own move and a new dwell's), and a pair the reference never saw (1.2 → 0.4) is in its validation set
    write(big, "train", [move("a/0", 0.0, 0.4, "inner"), move("a/2", 0.8, 0.0, "fit"), move("b/0", 0.8, 0.0, "fit")])
    write(big, "val", [move("a/1", 0.4, 0.8, "val"), move("b/1", 1.2, 0.4, "val")])
    return ref, big


def test_the_larger_recording_takes_the_reference_roles_pair_by_pair(workspaces, recording_size) -> None:
    ref, big = workspaces
    counts = recording_size.assign_roles(ref, big, "nylon")

    folder = big / "data/processed/nylon/dataset"
    train, val = pd.read_parquet(folder / "train.parquet"), pd.read_parquet(folder / "val.parquet")
    assert dict(zip(train.sample_id, train.fold)) == {"a/0": "fit", "a/1": "inner", "b/1": "fit"}
    assert val.sample_id.tolist() == ["a/2", "b/0"]  # both moves of the held-out pair, in the split's order
    assert set(val.fold) == {"val"}
    assert counts == {"train": {"fit": 2, "inner": 1}, "val": {"val": 2}}


def test_a_larger_recording_without_the_reference_moves_is_refused(workspaces, recording_size) -> None:
    ref, big = workspaces
    write(big, "val", [move("a/1", 0.4, 0.8, "val", di=1.5), move("b/1", 1.2, 0.4, "val")])  # another recording
    with pytest.raises(SystemExit, match="di_mm differ"):
        recording_size.assign_roles(ref, big, "nylon")
