"""Schemathesis over the service's OpenAPI schema: no 5xx, every answer matches its schema."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.service_harness import TOKEN, Server, write_config


def test_schemathesis_finds_no_server_error_and_no_schema_violation(tmp_path: Path) -> None:
    server = Server(write_config(tmp_path, sim={"fault_endpoint": True}))
    try:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "schemathesis.cli",
                "run",
                f"{server.url}/openapi.json",
                "--checks",
                "not_a_server_error,response_schema_conformance",
                "--header",
                f"Authorization: Bearer {TOKEN}",
                "--max-examples",
                "25",
                "--generation-deterministic",
                "--request-timeout",
                "10",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
        assert " passed" in out.stdout
        # And the server survived all of it.
        assert server.get("/healthz").json()["ok"] is True
    finally:
        server.stop()
