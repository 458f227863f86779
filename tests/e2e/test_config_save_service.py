"""``POST /api/config/save`` on the real server: the gains in force written beside the start-up
config and loadable by the project's loader, never over a file, names validated, audited, token
required."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from server.client import ArcsyncClient, Conflict, Invalid, Unauthorized
from server.config import load_config
from server.config.building import build
from tests.service_harness import Server, operator, rest_server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with rest_server(tmp_path_factory.mktemp("config-save")) as srv:
        yield srv


@pytest.fixture
def arc(server: Server) -> Iterator[ArcsyncClient]:
    with operator(server, enable=False) as client:
        yield client


def yaml_files(folder: Path) -> set[str]:
    return {p.name for p in folder.glob("*.yaml")}


def test_the_gains_in_force_are_saved_and_load_back(arc: ArcsyncClient, server: Server) -> None:
    before = arc.gains("arc")["gains"]
    k = [0.35, 0.4, 0.45]
    theta1 = [[0.0011, 0.021, -0.9], [0.0013, 0.026, -0.9], [0.0009, 0.017, -0.9]]
    arc.set_gains({"k_v_s_mm": k, "theta_min": theta1}, controller="arc")
    arc.set_gains({"kd_v_s_mm": [0.25, 0.26, 0.27]}, controller="pid")
    saved = arc.save_config("tuned.yaml")
    path = Path(saved["path"])
    assert path == server.config.with_name("tuned.yaml")
    assert saved["controller"] == "arc"
    cfg = load_config(path)  # the project's own loader
    assert cfg.loop.controller == "arc"
    _, _, controllers = build(path)
    assert controllers["arc"].k_v_s_mm.tolist() == k
    assert controllers["arc"].theta_min.tolist() == theta1
    assert controllers["pid"].kd_v_s_mm.tolist() == [0.25, 0.26, 0.27]
    # What was not changed is what the start-up file had.
    assert controllers["arc"].gamma.tolist() == before["gamma"]
    assert controllers["arc"].theta_max.tolist() == before["theta_max"]
    # The safety limits and estimator are those in force (the start-up file's).
    started = load_config(server.config)
    assert cfg.safety == started.safety and cfg.velocity_estimator == started.velocity_estimator
    # AC keeps its own (unchanged) box, which the shared estimates section cannot hold beside ARC's.
    assert any(line.startswith("ac.theta_min:") for line in saved["not_saved"])
    events = arc.events(kind="write", limit=10000)
    assert any(e["message"] == "save config tuned.yaml" and e["actor"] == "api" for e in events)


def test_an_existing_file_is_never_written_over(arc: ArcsyncClient, server: Server) -> None:
    first = arc.save_config("once.yaml")
    text = Path(first["path"]).read_text()
    arc.set_gains({"k_v_s_mm": [0.31, 0.31, 0.31]}, controller="arc")
    with pytest.raises(Conflict) as refused:
        arc.save_config("once.yaml")
    assert refused.value.field == "file_name"
    assert Path(first["path"]).read_text() == text
    with pytest.raises(Conflict):
        arc.save_config(server.config.name)  # the start-up file itself


@pytest.mark.parametrize("name", ["../up.yaml", "sub/x.yaml", "x.yml", ".hidden.yaml", "a\\b.yaml", "x.yaml.txt"])
def test_a_name_that_is_not_a_plain_yaml_file_name_is_refused(arc: ArcsyncClient, server: Server, name: str) -> None:
    folder = server.config.parent
    before = yaml_files(folder) | yaml_files(folder.parent)
    with pytest.raises(Invalid) as refused:
        arc.save_config(name)
    assert refused.value.field == "file_name"
    assert yaml_files(folder) | yaml_files(folder.parent) == before


def test_without_a_name_the_server_picks_a_new_one(arc: ArcsyncClient, server: Server) -> None:
    saved = arc.save_config()
    assert saved["file_name"].startswith("config.saved-") and saved["file_name"].endswith(".yaml")
    assert Path(saved["path"]).parent == server.config.parent
    load_config(saved["path"])


def test_saving_needs_the_token(server: Server) -> None:
    folder = server.config.parent
    before = yaml_files(folder)
    with ArcsyncClient(server.url) as anonymous, pytest.raises(Unauthorized):
        anonymous.save_config("nope.yaml")
    assert yaml_files(folder) == before


def test_two_saves_without_a_name_make_two_files(arc: ArcsyncClient) -> None:
    first, second = arc.save_config(), arc.save_config()
    assert first["path"] != second["path"]
    assert Path(first["path"]).exists() and Path(second["path"]).exists()
