"""``POST /api/tuning`` against the real server: validated at the edge (token, bounds, NaN, the space
file by name and by content), run offline in a worker with progress, one at a time, results and
the Pareto figure over REST, and the live machine untouched."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from server.config import load_config
from tests.service_harness import AUTH, Server, write_config
from tests.tuning_helpers import SMALL_SPACE

BODY = {"space": "tune-small.yaml", "budget": 6, "trials": 2, "seed": 4, "workers": 1}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("tuning-service")
    config = write_config(folder, server={"data_dir": "data"})
    (folder / "tune-small.yaml").write_text(yaml.safe_dump({**SMALL_SPACE, "holdout": {"trials": 3}}))
    bad = {**SMALL_SPACE, "gains": {"k_vs": {"low": 0.1, "high": 1.0}}}
    (folder / "tune-bad.yaml").write_text(yaml.safe_dump(bad))
    srv = Server(config)
    try:
        yield srv
    finally:
        srv.stop()


def detail(r: object) -> str:
    return str(r.json()["detail"])  # type: ignore[attr-defined]


def test_bad_requests_are_refused_naming_the_field(server: Server) -> None:
    assert server.post("/api/tuning", BODY, auth=False).status_code == 401
    r = server.post("/api/tuning", {**BODY, "budget": 0})
    assert r.status_code == 422 and "budget: 0" in detail(r), r.text
    r = server.post("/api/tuning", {**BODY, "space": "../reference.yaml"})
    assert r.status_code == 422 and "space" in detail(r)
    r = server.post("/api/tuning", {**BODY, "space": "tune-missing.yaml"})
    assert r.status_code == 422 and "tune-missing.yaml" in detail(r)
    r = server.post("/api/tuning", {**BODY, "space": "tune-bad.yaml"})
    assert r.status_code == 422 and "gains.k_vs: unknown gain" in detail(r), r.text
    r = server.post("/api/tuning", {**BODY, "workers": 1000})
    assert r.status_code == 422 and "workers" in detail(r)
    r = server.post("/api/tuning", {**BODY, "surprise": 1})
    assert r.status_code == 422 and "surprise" in detail(r)
    raw = json.dumps({**BODY, "trials": "x"}).replace('"x"', "NaN")
    r = server.http.post("/api/tuning", content=raw, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422 and "trials" in detail(r), r.text
    assert server.get("/api/tuning/999999").status_code == 404


def test_a_campaign_runs_offline_with_progress_and_results(server: Server) -> None:
    gains_before = {k: v for k, v in server.get("/api/gains").json().items() if k != "tick"}
    r = server.post("/api/tuning", BODY)
    assert r.status_code == 202, r.text
    tuning_id = r.json()["id"]
    assert r.json()["state"] == "running"
    assert server.post("/api/tuning", BODY).status_code == 409  # one at a time
    server.wait_for(lambda: server.get(f"/api/tuning/{tuning_id}").json()["state"] != "running", 180, "campaign")
    got = server.get(f"/api/tuning/{tuning_id}").json()
    assert got["state"] == "done", got["message"]
    assert got["progress"] == 1.0
    results = got["results"]
    assert results["evaluated"] == 6 and set(results["best"]["point"]) == set(SMALL_SPACE["gains"])  # type: ignore[arg-type]
    assert [row["family"] for row in results["holdout"]["families"]] == ["reference", "heavy"]
    png = server.get(f"/api/tuning/{tuning_id}/pareto.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content.startswith(b"\x89PNG")
    assert Path(results["db"]).is_file()
    # Offline: the machine is as it was, gains and state.
    assert {k: v for k, v in server.get("/api/gains").json().items() if k != "tick"} == gains_before
    assert server.state()["state"] == "disabled"
    # Applied through the gains API at standstill, and saved as a new config beside the old one.
    applied = server.post(f"/api/tuning/{tuning_id}/apply")
    assert applied.status_code == 200, applied.text
    point = results["best"]["point"]
    arc = server.get("/api/gains", params={"controller": "arc"}).json()["gains"]
    assert arc["k_v_s_mm"] == [point["k_v_s_mm"]] * 3
    assert [row[2] for row in arc["epsilon"]] == [point["epsilon_d"]] * 3
    assert [row[2] for row in arc["gamma"]] == [point["gamma_d"]] * 3
    saved = Path(applied.json()["config_path"])
    assert saved.parent == server.config.parent and saved != server.config
    assert load_config(saved).controllers.arc.k_v_s_mm == [point["k_v_s_mm"]] * 3  # type: ignore[attr-defined]
    assert server.post(f"/api/tuning/{tuning_id}/apply", auth=False).status_code == 401
    assert server.post("/api/tuning/999999/apply").status_code == 404
    # The record survives in the run store (kind tuning).
    runs = server.get("/api/runs", params={"kind": "tuning"}).json()
    assert any(run["id"] == tuning_id for run in (runs["runs"] if isinstance(runs, dict) else runs))
