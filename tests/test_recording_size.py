"""benchmarks/recording_size.py gives a larger recording the reference's split, pair by pair: no move of a pair the
reference holds out may reach the larger model's training set, or its evaluation would judge moves it learned."""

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


def write(root: Path, name: str, rows: list[tuple[str, int, float, float, str]]) -> None:
    folder = root / "data/processed/nylon/dataset"
    folder.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(rows, columns=["session", "index", "p_from_w", "target_power_w", "fold"])
    frame["payload"] = range(len(frame))
    frame.to_parquet(folder / f"{name}.parquet", index=False)


def test_the_larger_recording_takes_the_reference_roles_pair_by_pair(tmp_path: Path, recording_size) -> None:
    ref, big = tmp_path / "ref", tmp_path / "big"
    write(ref, "train", [("a", 0, 0.0, 0.4, "fit"), ("a", 1, 0.4, 0.8, "inner")])
    write(ref, "val", [("a", 2, 0.8, 0.0, "val")])
    # the larger recording's own split drew other pairs: the reference's validation pair is in its training set,
    # and a pair the reference never saw (1.2 → 0.4) is in its validation set
    write(big, "train", [("b", 0, 0.0, 0.4, "inner"), ("b", 1, 0.8, 0.0, "fit"), ("c", 0, 0.8, 0.0, "fit")])
    write(big, "val", [("b", 2, 0.4, 0.8, "val"), ("c", 1, 1.2, 0.4, "val")])

    counts = recording_size.assign_roles(ref, big, "nylon")

    folder = big / "data/processed/nylon/dataset"
    train, val = pd.read_parquet(folder / "train.parquet"), pd.read_parquet(folder / "val.parquet")
    roles = {(r.p_from_w, r.target_power_w): r.fold for r in train.itertuples()}
    assert roles == {(0.0, 0.4): "fit", (0.4, 0.8): "inner", (1.2, 0.4): "fit"}
    assert sorted(zip(val.p_from_w, val.target_power_w)) == [(0.8, 0.0), (0.8, 0.0)]  # both its moves, held out
    assert set(val.fold) == {"val"}
    assert counts == {"train": {"fit": 2, "inner": 1}, "val": {"val": 2}}
    assert sorted(train.payload.tolist() + val.payload.tolist()) == [0, 0, 1, 1, 2]  # every row kept, none twice
