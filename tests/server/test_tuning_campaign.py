"""A campaign on a local Dask cluster: the same best point on 1 and 2 workers (fixed generations,
told in index order, seeds from the campaign seed and the index), every evaluation recorded once,
the baseline first, the held-out check side by side, the Pareto PNG."""

from __future__ import annotations

from pathlib import Path

from server.tuning.campaign import CampaignRequest, run_campaign
from server.tuning.cluster import dask_client
from server.tuning.space import load_space
from server.tuning.store import TuningStore
from tests.tuning_helpers import campaign_files

BUDGET = 14  # 10 random start-up candidates, then TPE: the modelled phase is in the comparison too


def campaign(tmp_path: Path, workers: int) -> tuple[dict[str, object], list[dict[str, object]]]:
    config, space_path = campaign_files(tmp_path)
    space = load_space(space_path, config)
    store = TuningStore(tmp_path / "tuning.sqlite3")
    request = CampaignRequest(config, space, BUDGET, 3, 5, holdout=workers == 2, figure_dir=tmp_path)
    try:
        with dask_client(workers, None) as client:
            summary = run_campaign(client, request, store, f"local:{workers}")
        return summary, store.evaluations(int(summary["campaign_id"]))  # type: ignore[call-overload]
    finally:
        store.close()


def test_one_and_two_workers_give_the_same_best_point(tmp_path: Path) -> None:
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    one, evals_one = campaign(tmp_path / "one", 1)
    two, evals_two = campaign(tmp_path / "two", 2)
    assert one["best"] == two["best"]
    # Not only the best: every candidate and its value, whatever order results came in.
    assert [(e["index"], e["point"], e["value"]) for e in evals_one] == [
        (e["index"], e["point"], e["value"]) for e in evals_two
    ]
    assert [e["index"] for e in evals_two] == list(range(BUDGET))
    assert len({e["worker"] for e in evals_two}) == 2  # both workers took part
    # The config's own gains are candidate 0 (they are a point of this space).
    assert evals_one[0]["point"] == {"k_v_s_mm": 0.3, "epsilon_d": 8.0, "gamma_d": 2.0}
    assert one["baseline"] is not None and one["baseline"]["value"] == evals_one[0]["value"]  # type: ignore[index]
    assert Path(str(two["figure"])).read_bytes().startswith(b"\x89PNG")
    holdout = two["holdout"]
    assert isinstance(holdout, dict)
    assert [row["family"] for row in holdout["families"]] == ["reference", "heavy"]
    for row in holdout["families"]:
        assert {row[c]["controller"] for c in ("tuned", "config", "pid")} == {"arc", "pid"}
        assert row["tuned"]["trials"] == 4 and row["tuned"]["finite"]
