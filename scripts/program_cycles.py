"""Run the reference move there and back as a motion program of N cycles, and print its per-cycle table.

    .venv/bin/python scripts/program_cycles.py --serve configs/reference.yaml --cycles 200
    .venv/bin/python scripts/program_cycles.py --url http://127.0.0.1:8000 --token-file data/token

``--serve`` starts its own server on a copy of the config in a temporary folder (its own database);
``--url`` drives a running one.  Prints the first and last cycles and every 20th, the maxima, the
drift from the first to the last cycle, and with ``--json`` the whole program as the API gives it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from server.bench.launcher import copy_config, running_server
from server.client import ArcsyncClient, Ended
from server.config import load_config

TOKEN = "program-cycles-0123456789abcdef"


@contextlib.contextmanager
def client_for(args: argparse.Namespace) -> Iterator[ArcsyncClient]:
    if args.serve is None:
        with ArcsyncClient(args.url, token_file=args.token_file) as arc:
            yield arc
        return
    with tempfile.TemporaryDirectory(prefix="arcsync-program-") as tmp:
        config = copy_config(Path(args.serve).resolve(), Path(tmp))
        with running_server(config, TOKEN) as server, ArcsyncClient(server.url, TOKEN) as arc:
            yield arc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--serve", help="start a server on (a copy of) this config")
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--token-file", default="data/token")
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--json", action="store_true", help="print the whole program as JSON")
    args = parser.parse_args()
    ref = load_config(args.serve or "configs/reference.yaml").trajectory
    segments = [
        {"kind": "move", "targets_mm": list(ref.targets_mm), "duration_s": ref.duration_s, "profile": ref.profile},
        {"kind": "move", "targets_mm": list(ref.start_mm), "duration_s": ref.duration_s, "profile": ref.profile},
    ]
    with client_for(args) as arc:
        if arc.state()["state"] != "enabled":
            arc.enable()
        t0 = time.monotonic()
        started = arc.start_program(segments, cycles=args.cycles, name=f"reference there and back x{args.cycles}")
        try:
            program = arc.wait_program(started["id"], timeout_s=args.cycles * 4 * ref.duration_s + 60)
        except Ended as exc:
            print(f"program {started['id']} {exc.state}: {exc.reason}", file=sys.stderr)
            return 1
        wall_s = time.monotonic() - t0
        rows = program["per_cycle"]
        run = arc.get_run(program["id"])
    if args.json:
        print(json.dumps(program, indent=1))
        return 0
    print(f"program {program['id']}: {program['state']}, {program['cycles_done']} of {program['cycles']} cycles")
    print(f"per-cycle rows stored: {run['n_samples']} (run {run['id']}, kind {run['kind']}, state {run['state']})")
    print(
        f"wall time {wall_s:.1f} s ({wall_s / max(1, len(rows)):.3f} s per cycle of {2 * ref.duration_s:g} s of motion)"
    )
    print(f"{'cycle':>6} {'max tracking [um]':>18} {'max sync [um]':>14}")
    for row in rows:
        if row["cycle"] in (1, len(rows)) or row["cycle"] % 20 == 0:
            print(
                f"{row['cycle']:>6} {row['max_tracking_error_mm'] * 1e3:>18.2f} {row['max_sync_error_mm'] * 1e3:>14.2f}"
            )
    tracking = [r["max_tracking_error_mm"] * 1e3 for r in rows]
    sync = [r["max_sync_error_mm"] * 1e3 for r in rows]
    print(f"max over cycles: tracking {max(tracking):.2f} um, sync {max(sync):.2f} um")
    print(f"min over cycles: tracking {min(tracking):.2f} um, sync {min(sync):.2f} um")
    print(f"last - first cycle: tracking {tracking[-1] - tracking[0]:+.2f} um, sync {sync[-1] - sync[0]:+.2f} um")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
