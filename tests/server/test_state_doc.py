"""The state server's ``/api/state`` rendering and its imports, without a server.

- :func:`server.api.state_doc.render_json` gives the bytes FastAPI's own path gives
  (:func:`server.api.render_cache.json_bytes`), non-finite floats and all;
- the state server's module imports neither FastAPI nor pydantic nor numba nor the config: it
  starts beside the loop at ``serve``'s start, and each of them is time before its first answer.
"""

from __future__ import annotations

import json
import subprocess
import sys

from server.api.render_cache import json_bytes
from server.api.state_doc import render_json
from server.api.state_process import StateServerSpec
from tests.paths import ROOT

HEAVY = ("fastapi", "pydantic", "numba", "starlette.applications", "uvicorn", "server.config", "server.cli")


def test_render_json_is_the_apis_rendering() -> None:
    document = {
        "state": "enabled",
        "positions_mm": [1e16, 1e-7, 0.1],
        "command_v": [float("nan"), float("inf"), -float("inf")],
        "fault": None,
        "queue": [],
        "loop": {"realtime": True, "cycles": 2**40, "p99_us": 123456789.123456789},
        "message": 'é\u2028 "quoted"',
        "nested": [[0.0, -0.0], {"x": [None, False]}],
    }
    assert render_json(document) == json_bytes(document)
    assert json.loads(render_json(document))["command_v"] == [None, None, None]


def test_the_state_server_imports_nothing_heavy() -> None:
    code = "import sys, server.api.state_server; print(' '.join(sorted(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    modules = set(loaded.stdout.split())
    assert not {name for name in HEAVY if name in modules}


def test_the_spec_crosses_the_command_line_unchanged() -> None:
    spec = StateServerSpec(
        "127.0.0.1", 8000, "/tmp/x/api.sock", "/tmp/data", "r", "s", "n", 12, 34, 1e-3, "sim", 0.05,
        30.0, 500.0, 200.0, 16384, 100, 65536, 5.0, 5.0, 1000,
    )  # fmt: skip
    assert StateServerSpec.from_json(spec.to_json()) == spec
