"""Offline jobs (experiments, tuning campaigns) found again after a restart, from real SQLite."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.service.errors import ServiceError
from server.service.experiments import ExperimentRunner
from server.service.storage import Storage
from server.service.tuning import TuningRunner


def test_a_finished_experiment_is_read_back_from_storage_by_a_new_runner(tmp_path: Path) -> None:
    storage = Storage(tmp_path / "runs.sqlite3")
    params = {"controllers": ["pid", "arc"], "trials": 7, "seed": 3}
    run_id = storage.create_run("experiment", params, ["none"])
    results = {"pid": {"max_tracking_error_mm": 0.5}, "arc": {"max_tracking_error_mm": 0.1}}
    storage.finish_run(run_id, "done", {"results": results}, None)

    # A new runner, as after a restart: nothing in memory, the run in storage.
    found = ExperimentRunner(tmp_path / "config.yaml", storage).require(run_id)
    body = found.public()
    assert (body["id"], body["state"], body["progress"]) == (run_id, "done", 1.0)
    assert (body["controllers"], body["trials"], body["seed"]) == (["pid", "arc"], 7, 3)
    assert body["comparison"]["max_tracking_error_mm"] == {"pid": 0.5, "arc": 0.1}


def test_a_run_of_another_kind_or_none_is_not_found_with_the_path_and_noun(tmp_path: Path) -> None:
    storage = Storage(tmp_path / "runs.sqlite3")
    experiment = storage.create_run("experiment", {"controllers": ["arc"], "trials": 1, "seed": 0}, ["none"])
    runner = TuningRunner(tmp_path / "config.yaml", tmp_path, storage)
    assert runner.get(experiment) is None
    with pytest.raises(ServiceError) as refused:
        runner.require(experiment)
    assert str(refused.value.detail) == f"tuning/{experiment}: no such campaign"
    with pytest.raises(ServiceError) as missing:
        ExperimentRunner(tmp_path / "config.yaml", storage).require(experiment + 100)
    assert str(missing.value.detail) == f"experiments/{experiment + 100}: no such experiment"
