"""The ``arcsync`` command line: ``simulate``, ``serve``, ``bench``, ``identify`` and ``tune``.

Bad flags and bad configs print one clear message on stderr and exit 2; a run that completes
exits 0 whatever its figures (they are data, not errors).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from arcsync_core.errors import ArcsyncError, ConfigError, ParameterError
from arcsync_core.registry import CONTROLLER_NAMES
from arcsync_core.workers import available_workers

# The numerical core (numpy, the compiled kernel: ~0.6 s of imports) is imported by the commands
# that compute, not here: ``serve`` starts its loop process (a spawn, which imports this module
# again) and loads its config first, and both would wait on it.
if TYPE_CHECKING:
    from arcsync_core.sim_types import SimResult
    from server.api.state_process import PublicAddress
    from server.config import ArcsyncConfig

MAX_TRIALS = 100_000
MAX_BUDGET = 100_000
MAX_TUNE_WORKERS = 256
MIN_PERIOD_MS = 0.05
"""``bench latency --period-ms`` bounds [ms] (as :data:`server.bench.latency.MIN_PERIOD_S` and ``MAX_PERIOD_S``)."""
MAX_PERIOD_MS = 100.0
BENCH_SECONDS = 60.0
"""``bench --seconds`` default [s] (``bench latency``: :data:`LATENCY_SECONDS`)."""
LATENCY_SECONDS = 10.0
T = TypeVar("T", int, float)

# The rows of the readable table: (JSON key, label, format).
TABLE_ROWS: tuple[tuple[str, str, str], ...] = (
    ("max_tracking_error_mm", "max tracking error [mm]", "{:.4f}"),
    ("max_sync_error_mm", "max sync error [mm]", "{:.4f}"),
    ("rms_tracking_error_mm", "RMS tracking error [mm]", "{:.4f}"),
    ("rms_sync_error_mm", "RMS sync error [mm]", "{:.4f}"),
    ("max_final_error_mm", "max final error [mm]", "{:.4f}"),
    ("peak_command_v", "peak command [V]", "{:.3f}"),
    ("rms_command_v", "RMS command [V]", "{:.3f}"),
    ("saturation_fraction", "time saturated [-]", "{:.4f}"),
    ("estimates_in_bounds", "estimates in their box", "{}"),
    ("success", "finite (no NaN)", "{}"),
)


def _bounded(name: str, convert: Callable[[str], T], noun: str, low: T, high: T) -> Callable[[str], T]:
    """An argparse type: ``convert`` the text, then require ``low <= value <= high``."""

    def parse(text: str) -> T:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not {noun}") from None
        # NaN fails every comparison, so the range check alone refuses it (and inf is out of range).
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{name}: {value} must be in [{low:g}, {high:g}]")
        return value

    return parse


def _bounded_int(name: str, low: int, high: int) -> Callable[[str], int]:
    return _bounded(name, int, "an integer", low, high)


def _bounded_float(name: str, low: float, high: float) -> Callable[[str], float]:
    return _bounded(name, float, "a number", low, high)


def _seed_list(text: str) -> list[int]:
    """``--seeds 0,3,7``: distinct integers >= 0, at most 20."""
    try:
        seeds = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} must be comma-separated integers, e.g. 0,3,7") from None
    if not seeds or len(seeds) > 20 or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r} must list 1 to 20 distinct seeds >= 0")
    return seeds


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arcsync", description="Synchronised multi-axis motion with ARC.")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="run the closed loop over many randomised trials")
    sim.add_argument("--config", required=True, type=Path, help="YAML scenario, e.g. configs/reference.yaml")
    sim.add_argument("--controller", choices=CONTROLLER_NAMES, default="arc", help="controller to run (default arc)")
    sim.add_argument("--compare", action="store_true", help="run pid, ac and arc on the same trials side by side")
    sim.add_argument("--trials", type=_bounded_int("--trials", 1, MAX_TRIALS), default=10, help="number of trials")
    sim.add_argument(
        "--seed",
        type=_bounded_int("--seed", 0, 2**32 - 1),
        default=None,
        help="seed of the plant draws (default: the config's seed)",
    )
    sim.add_argument(
        "--workers",
        type=_bounded_int("--workers", 1, available_workers()),
        default=None,
        help=f"cores to spread the trials over (default: all {available_workers()})",
    )
    sim.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sim.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write the paper's figures as PNG")
    sim.add_argument("--no-progress", action="store_true", help="never show a progress bar")

    serve = sub.add_parser("serve", help="run the control service (REST, WebSocket telemetry) on the HAL")
    serve.add_argument("--config", required=True, type=Path, help="YAML config, e.g. configs/reference.yaml")
    serve.add_argument("--host", default=None, help="bind address (default: the config's, 127.0.0.1)")
    serve.add_argument("--port", type=_bounded_int("--port", 0, 65535), default=None, help="TCP port")
    serve.add_argument(
        "--estop-port",
        type=_bounded_int("--estop-port", 0, 65535),
        default=None,
        help="the e-stop listener's TCP port (0: any free one, see /healthz; default: "
        "server.estop.port, else the API's port + 1)",
    )
    serve.add_argument(
        "--no-state-server",
        action="store_true",
        help="uvicorn serves every request itself, GET /api/state too (default: a process of its own "
        "answers GET /api/state from shared memory on the same port and passes the rest to uvicorn)",
    )

    bench = sub.add_parser("bench", help="benchmarks that print ratios measured side by side")
    bench.add_argument(
        "target",
        choices=("core", "service", "canopen", "identify", "loop", "latency", "startup", "tune", "console"),
        help="what to measure: core (simulator, controller step), service (the running server), "
        "loop (the control loop's own cost per period, in process and in the loop process), "
        "canopen (the reference move on emulated CiA 402 drives against the sim HAL), "
        "identify (live identification against the sim plant's truth) or latency (the loop's "
        "own timing on this host with no work: what the platform alone does to the loop), "
        "startup (serve's time to its first 200 of GET /api/state, with and without the state server) "
        "tune (a tuning campaign on 1 and on 2 local workers: speed-up and the same best point) "
        "or console (watcher page loads in Chromium: ms from the console's load to live plots)",
    )
    bench.add_argument(
        "--config",
        type=Path,
        default=None,
        help="default configs/reference.yaml (canopen: configs/canopen-virtual.yaml)",
    )
    bench.add_argument(
        "--trials",
        type=_bounded_int("--trials", 1, MAX_TRIALS),
        default=None,
        help="core: batch size (default 1000); identify: ARC trials per seed (default 100); tune: trials per "
        "family and evaluation (default 20)",
    )
    bench.add_argument(
        "--seconds",
        type=_bounded_float("--seconds", 1.0, 3600.0),
        default=None,
        help="service: length of each phase, unloaded and loaded [s]; canopen: length of each "
        "canopen run [s]; loop: how long the loop process runs [s] (default 60); "
        "latency: length of the probe [s] (default 10)",
    )
    bench.add_argument(
        "--period-ms",
        type=_bounded_float("--period-ms", MIN_PERIOD_MS, MAX_PERIOD_MS),
        default=None,
        help="latency: the probe's period [ms] (default: the config's sample_period_s)",
    )
    bench.add_argument(
        "--rate-rps",
        type=_bounded_float("--rate-rps", 1.0, 2000.0),
        default=200.0,
        help="service: requests/s the load client offers in the loaded phase, round-robin over its "
        "endpoints (default 200)",
    )
    bench.add_argument(
        "--browser",
        action="store_true",
        help="service: add a third condition, the loaded one with the console open in Chromium",
    )
    bench.add_argument(
        "--seeds",
        type=_seed_list,
        default=[0, 3, 7, 11, 19],
        help="identify: comma-separated sim plant seeds (default 0,3,7,11,19)",
    )
    bench.add_argument(
        "--runs",
        type=_bounded_int("--runs", 1, 50),
        default=5,
        help="startup: starts of serve in each mode (default 5; the figure is their median)",
    )
    bench.add_argument(
        "--loads",
        type=_bounded_int("--loads", 1, 200),
        default=20,
        help="console: watcher page loads, each in a fresh browser context (default 20)",
    )
    bench.add_argument(
        "--space", type=Path, default=None, help="tune: the space file (default configs/tune-bench.yaml)"
    )
    bench.add_argument(
        "--budget", type=_bounded_int("--budget", 1, MAX_BUDGET), default=None, help="tune: evaluations (default 200)"
    )
    bench.add_argument("--json", action="store_true", help="print the figures as JSON")

    tune = sub.add_parser("tune", help="search ARC's gains for the worst plant of the box (Optuna, Dask)")
    tune.add_argument("--config", required=True, type=Path, help="YAML config whose gains are tuned")
    tune.add_argument("--space", required=True, type=Path, help="YAML space file, e.g. configs/tune-reference.yaml")
    tune.add_argument("--budget", required=True, type=_bounded_int("--budget", 1, MAX_BUDGET), help="evaluations")
    tune.add_argument(
        "--trials",
        required=True,
        type=_bounded_int("--trials", 1, MAX_TRIALS),
        help="trials per family and evaluation (a family may fix its own)",
    )
    tune.add_argument("--seed", required=True, type=_bounded_int("--seed", 0, 2**32 - 1), help="campaign seed")
    where = tune.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=_bounded_int("--workers", 1, MAX_TUNE_WORKERS),
        default=None,
        help=f"processes of the local Dask cluster, one thread each (default {available_workers()})",
    )
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    tune.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    tune.add_argument(
        "--write-config", action="store_true", help="write the best point into a new config beside --config"
    )
    tune.add_argument(
        "--force",
        action="store_true",
        help="with --write-config: write it even if the tuned gains fail the held-out check (its header says so)",
    )
    tune.add_argument("--no-progress", action="store_true", help="never show a progress bar")

    ident = sub.add_parser("identify", help="fit θ1, θ2 and Coulomb friction per axis to a recorded trace")
    ident.add_argument(
        "--trace",
        required=True,
        type=Path,
        metavar="FILE.csv",
        help="CSV with columns t_s, measured_mm_0..2, command_v_0..2 (the service's trace CSV)",
    )
    ident.add_argument(
        "--command-limit",
        type=_bounded_float("--command-limit", 1e-3, 1e3),
        default=10.0,
        help="command limit [V]: samples at it are saturated and not used (default 10)",
    )
    ident.add_argument(
        "--min-speed",
        type=_bounded_float("--min-speed", 1e-3, 1e4),
        default=8.0,
        help="[mm/s] windows with a slower sample (stiction, Stribeck) are not used (default 8)",
    )
    ident.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return parser


def result_summary(result: SimResult) -> dict[str, Any]:
    """The JSON figures of one controller's run."""
    out: dict[str, Any] = {"controller": result.controller, "trials": result.n_trials, "seed": result.seed}
    out.update(result.metrics.summary())
    out["success"] = result.success
    out["message"] = result.message
    return out


def format_table(summaries: dict[str, dict[str, Any]]) -> str:
    """A readable table: one column per controller, one row per figure."""
    names = list(summaries)
    first = summaries[names[0]]
    head = f"{first['trials']} trials, seed {first['seed']}"
    width = max(len(label) for _, label, _ in TABLE_ROWS)
    lines = [head, f"{'':{width}}  " + "  ".join(f"{n:>10}" for n in names)]
    for key, label, fmt in TABLE_ROWS:
        cells = []
        for n in names:
            value = summaries[n].get(key)
            cells.append(f"{'-' if value is None else fmt.format(value):>10}")
        lines.append(f"{label:{width}}  " + "  ".join(cells))
    return "\n".join(lines)


def _run_simulate(args: argparse.Namespace) -> int:
    from arcsync_core.controllers import AdaptiveController
    from arcsync_core.simulate import simulate
    from server.config.building import build

    cfg, scenario, controllers = build(args.config)
    seed = cfg.seed if args.seed is None else args.seed
    kinds: list[str] = list(CONTROLLER_NAMES) if args.compare else [args.controller]
    results: dict[str, SimResult] = {}
    for kind in kinds:
        bar = None
        if not args.no_progress and args.trials * scenario.n_samples >= 200_000:
            from tqdm import tqdm

            bar = tqdm(total=100, desc=f"{kind} × {args.trials}", unit="%", file=sys.stderr, leave=False)

        def tick(fraction: float, bar: Any = bar) -> None:
            if bar is not None:
                bar.n = round(100 * fraction)
                bar.refresh()

        results[kind] = simulate(scenario, controllers[kind], args.trials, seed, progress=tick, workers=args.workers)
        if bar is not None:
            bar.close()
    summaries = {k: result_summary(r) for k, r in results.items()}
    if args.plots is not None:
        from server.service.figures import write_figures

        boxes: dict[str, tuple[Any, Any]] = {
            k: (c.theta_min, c.theta_max) for k, c in controllers.items() if isinstance(c, AdaptiveController)
        }
        paths = write_figures(results, args.plots, boxes=boxes)
        print(f"wrote {len(paths)} figures to {args.plots}", file=sys.stderr)
    if args.json:
        payload = summaries if args.compare else summaries[kinds[0]]
        json.dump(payload, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_table(summaries))
    return 0


def _emit(figures: Any, as_json: bool, table: Callable[[Any], str]) -> int:
    """Print ``figures`` as indented JSON or as the readable ``table``; the exit code: 1 when the
    figures carry a verdict (``passed``) and it failed, so that scripts need not parse them."""
    if as_json:
        json.dump(figures, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(table(figures))
    return 1 if isinstance(figures, dict) and figures.get("passed") is False else 0


def _run_bench(args: argparse.Namespace) -> int:
    if args.config is None:
        args.config = Path("configs/canopen-virtual.yaml" if args.target == "canopen" else "configs/reference.yaml")
    if args.period_ms is not None and args.target != "latency":
        raise ParameterError(f"--period-ms: {args.period_ms:g} is for bench latency only, not bench {args.target}")
    if args.seconds is None:
        args.seconds = LATENCY_SECONDS if args.target == "latency" else BENCH_SECONDS
    if args.target == "console":
        from server.bench.console_load import format_console_bench, run_console_bench

        return _emit(run_console_bench(args.config, args.loads), args.json, format_console_bench)
    if args.target == "latency":
        from server.bench.latency import format_latency, run_latency_bench

        period_s = None if args.period_ms is None else args.period_ms * 1e-3
        return _emit(run_latency_bench(args.config, args.seconds, period_s), args.json, format_latency)
    if args.target != "tune" and (args.space is not None or args.budget is not None):
        raise ParameterError(f"--space, --budget: are for bench tune only, not bench {args.target}")
    if args.target == "tune":
        from server.bench.tune import DEFAULT_BUDGET, DEFAULT_TRIALS, format_tune_bench, run_tune_bench

        space = args.space or Path("configs/tune-bench.yaml")
        figures = run_tune_bench(args.config, space, args.budget or DEFAULT_BUDGET, args.trials or DEFAULT_TRIALS)
        return _emit(figures, args.json, format_tune_bench)
    if args.target == "canopen":
        from server.bench.canopen import format_canopen_bench, run_canopen_bench

        return _emit(run_canopen_bench(args.config, seconds=args.seconds), args.json, format_canopen_bench)
    if args.target == "identify":
        from server.bench.identify import format_identify_bench, run_identify_bench

        figures = run_identify_bench(args.config, args.seeds, args.trials or 100)
        return _emit(figures, args.json, format_identify_bench)
    if args.target == "loop":
        from server.bench.loop import format_loop_bench, run_loop_bench

        return _emit(run_loop_bench(args.config, seconds=args.seconds), args.json, format_loop_bench)
    if args.target == "startup":
        from server.bench.startup import format_startup_bench, run_startup_bench

        return _emit(run_startup_bench(args.config, args.runs), args.json, format_startup_bench)
    if args.target == "service":
        from server.bench.service import format_service_bench, run_service_bench

        figures = run_service_bench(args.config, seconds=args.seconds, rate_rps=args.rate_rps, browser=args.browser)
        return _emit(figures, args.json, format_service_bench)

    from arcsync_core.controllers import AdaptiveController
    from server.bench.core import format_core_bench, run_core_bench
    from server.config.building import build

    cfg, scenario, controllers = build(args.config)
    arc = controllers["arc"]
    assert isinstance(arc, AdaptiveController)
    result = run_core_bench(scenario, arc, n_trials=args.trials or 1000, realtime_priority=cfg.loop.realtime_priority)
    if args.json:
        from dataclasses import asdict

        json.dump(asdict(result), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_core_bench(result))
    return 1 if result.failed else 0


def _run_serve(args: argparse.Namespace) -> int:
    from server.loop.launch import spawn, start_early

    # The loop process is spawned first: its imports and the compiled kernel's load (the longest
    # part of the start-up) run while this process validates the config and imports the web
    # stack.  Until it gets its spec it only loads the kernel (no HAL, no machine); a refused
    # config or bind ends it unused.  The service adopts it; it starts disabled: nothing moves
    # until someone enables it.
    spawned = spawn()
    try:
        cfg, host, port = _serve_settings(args)
    except BaseException:
        spawned.abandon()
        raise
    loop = start_early(args.config, cfg.sample_period_s, spawned=spawned)
    private: tempfile.TemporaryDirectory[str] | None = None
    public = None
    if not args.no_state_server:
        from server.api import state_process

        # The state server takes host:port and answers GET /api/state there itself, from the
        # loop's shared memory: started now, beside the loop, it answers as soon as the loop has
        # a row, while this process still imports the web stack; the app's lifespan adopts it.
        # uvicorn listens behind it on a Unix socket in a folder only this user can enter.
        private = tempfile.TemporaryDirectory(prefix="arcsync-api-")
        os.chmod(private.name, 0o700)
        public = state_process.PublicAddress(host, port, str(Path(private.name) / "api.sock"))
        data_dir = Path(cfg.server.data_dir)
        if not data_dir.is_absolute():
            data_dir = Path(args.config).resolve().parent / data_dir  # as the service resolves it
        data_dir.mkdir(parents=True, exist_ok=True)  # (the service makes it too; the disk figures need it now)
        state_process.start_early(state_process.state_server_spec(public, cfg, data_dir, loop, os.getpid()))
    try:
        return _serve_web(args, cfg, host, port, public)
    finally:
        if private is not None:
            private.cleanup()


def _serve_settings(args: argparse.Namespace) -> tuple[ArcsyncConfig, str, int]:
    """``serve``'s config, host and port, each checked (ArcsyncError naming what is wrong)."""
    from server.auth import check_bind, env_token
    from server.config import load_config

    env_token()  # a weak ARCSYNC_TOKEN is refused now, not after the loop and the web stack started
    cfg = load_config(args.config)
    if cfg.hal.kind == "canopen":
        from server.hal.canopen.settings import canopen_settings

        canopen_settings(cfg, args.config)  # refuse a missing EDS or a bus load above 70 % before serving
    host = args.host or cfg.server.host
    port = cfg.server.port if args.port is None else args.port
    check_bind(host)
    check_bind(cfg.server.estop.host)
    return cfg, host, port


def _serve_web(args: argparse.Namespace, cfg: ArcsyncConfig, host: str, port: int, public: PublicAddress | None) -> int:
    """``serve``'s web stack: uvicorn with the app, on ``host:port`` itself or behind the state
    server at ``public`` (already started)."""
    import uvicorn
    from uvicorn.config import STARTUP_FAILURE

    from server.api.app import create_app
    from server.api.edge import EdgeLimits, protocol_class

    estop_port = args.estop_port if args.estop_port is not None else cfg.server.estop.port
    if estop_port is None:
        estop_port = port + 1 if 0 < port < 65535 else 0
    limits = cfg.server.limits
    check_descriptors(limits.max_connections + cfg.server.estop.max_connections)
    edge = EdgeLimits(
        limits.max_header_bytes,
        limits.max_header_count,
        limits.max_body_bytes,
        limits.header_timeout_s,
        limits.body_timeout_s,
        limits.max_connections,
    )
    # http: uvicorn's httptools protocol with the bounds it lacks (server.edge); its own
    # limit_concurrency stays off: the edge refuses beyond max_connections at the accept instead.
    options: dict[str, Any] = {
        "log_level": "info",
        "ws_max_size": 65536,
        "http": protocol_class(edge),
        "timeout_keep_alive": limits.keep_alive_timeout_s,
        # The client is the socket's peer (behind the state server: the peer it names); a
        # forwarded header only from server.trusted_proxies (uvicorn's default believed any
        # local client's X-Forwarded-For, and the audit log named whoever it claimed to be).
        "proxy_headers": bool(cfg.server.trusted_proxies),
        "forwarded_allow_ips": ",".join(cfg.server.trusted_proxies) or None,
    }

    class ProbingServer(uvicorn.Server):
        """uvicorn's server, which starts ``serve``'s 1 s probe of the host's bare loop
        (:mod:`server.bench.latency`) once its sockets listen, not during the start-up: the
        probe spins through the end of each period at SCHED_FIFO, as the loop does, and on this
        2-core host that much CPU taken from the start-up (imports, the loop process's build)
        answered 0.1-0.9 s later.  From here (no thread polls whether the server listens yet,
        taking the GIL from the start-up) it costs the start-up nothing; the loop runs beside it,
        so it probes the host as the loop has it."""

        async def startup(self, sockets: list[socket.socket] | None = None) -> None:
            await super().startup(sockets)
            if self.started:
                from server.bench.latency import start_serve_probe

                start_serve_probe(cfg.sample_period_s, cfg.loop.realtime_priority)

    def run(config: uvicorn.Config) -> None:
        server = ProbingServer(config)
        # What uvicorn.run does for one worker without reload, with the server at hand.
        with contextlib.suppress(KeyboardInterrupt):
            server.run()
        if not server.started:
            sys.exit(STARTUP_FAILURE)

    if public is None:
        run(uvicorn.Config(create_app(args.config, estop_port), host=host, port=port, **options))
        return 0
    from server.api.state_process import BACKEND_KEEP_ALIVE_MARGIN_S

    # uvicorn's connections on the Unix socket are the state server's, which closes the clients'
    # idle ones itself and reuses its own at most keep_alive_timeout_s: uvicorn keeps them a
    # margin longer, so that it never closes one as a request is passed on through it.
    options["timeout_keep_alive"] = limits.keep_alive_timeout_s + BACKEND_KEEP_ALIVE_MARGIN_S
    run(uvicorn.Config(create_app(args.config, estop_port, public), uds=public.backend_path, **options))
    return 0


FD_RESERVE = 256
"""File descriptors the API process needs beyond its connections [-]: SQLite, pipes, shared memory,
the loop's and the console's sockets, the thread pool's."""


def check_descriptors(connections: int) -> None:
    """Refuse ``server.limits.max_connections`` that the process's file-descriptor limit cannot hold:
    past it every accept fails, the e-stop's included, which is what the limit is there to prevent."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and connections + FD_RESERVE > soft:
        raise ConfigError(
            f"server.limits.max_connections: {connections} connections (with the e-stop port's) "
            f"+ {FD_RESERVE} for the process is above its file-descriptor limit {soft} (ulimit -n); "
            f"lower it to at most {soft - FD_RESERVE} or raise the limit"
        )


# The trace columns the fit reads, named as in the service's trace CSV (server.machine.trace.TRACE_COLUMNS).
IDENTIFY_COLUMNS: tuple[str, ...] = (
    "t_s",
    *(f"measured_mm_{axis}" for axis in range(3)),
    *(f"command_v_{axis}" for axis in range(3)),
)


def _read_trace_csv(path: Path) -> tuple[Any, Any, Any]:
    """(t [s] (n,), measured [mm] (n, 3), command [V] (n, 3)) from a trace CSV; ParameterError if unreadable."""
    import csv

    import numpy as np

    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = [row for row in csv.reader(f) if row]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ParameterError(f"--trace: {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if not rows:
        raise ParameterError(f"--trace: {path}: the file is empty")
    header = [name.strip() for name in rows[0]]
    missing = [name for name in IDENTIFY_COLUMNS if name not in header]
    if missing:
        raise ParameterError(
            f"--trace: {path}: missing column(s) {', '.join(missing)}; the header is "
            f"{', '.join(header[:10])}{', ...' if len(header) > 10 else ''}"
        )
    where = [header.index(name) for name in IDENTIFY_COLUMNS]
    data = np.empty((len(rows) - 1, len(IDENTIFY_COLUMNS)))
    for i, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise ParameterError(f"--trace: {path} row {i + 2}: {len(row)} fields, the header has {len(header)}")
        for j, col in enumerate(where):
            try:
                data[i, j] = float(row[col])
            except ValueError:
                raise ParameterError(
                    f"--trace: {path} row {i + 2}, column {IDENTIFY_COLUMNS[j]}: {row[col]!r} is not a number"
                ) from None
    return data[:, 0], data[:, 1:4], data[:, 4:7]


def format_identification(summary: dict[str, Any]) -> str:
    """A readable table of :meth:`IdentificationResult.summary`: one column per axis, ± the 95 % half-width."""
    axes = summary["axes"]
    head = (
        f"{summary['duration_s']:.3f} s at {summary['sample_period_s'] * 1e3:g} ms, filter half-width "
        f"{summary['filter_half_width_s'] * 1e3:g} ms, samples faster than {summary['min_speed_mm_s']:g} mm/s "
        f"below ±{summary['command_limit_v']:g} V"
    )
    rows: list[tuple[str, list[str]]] = []
    for key, label in (
        ("theta1_v_s2_mm", "θ1 [V·s²/mm]"),
        ("theta2_v_s_mm", "θ2 [V·s/mm]"),
        ("coulomb_positive_v", "Coulomb + [V]"),
        ("coulomb_negative_v", "Coulomb - [V]"),
    ):
        cells = []
        for a in axes:
            low, high = a[f"{key}_ci95"]
            cells.append(f"{a[key]:.5g} ± {(high - low) / 2:.2g}")
        rows.append((label, cells))
    rows.append(("K0 [mm/(V·s)]", [f"{a['k0_mm_v_s']:.4g} ± {1.96 * a['k0_mm_v_s_se']:.2g}" for a in axes]))
    rows.append(("τ [s]", [f"{a['tau_s']:.4g} ± {1.96 * a['tau_s_se']:.2g}" for a in axes]))
    rows.append(("NRMSE [-]", [f"{a['nrmse']:.4f}" for a in axes]))
    rows.append(("samples used +/-", [f"{a['samples_positive']}/{a['samples_negative']}" for a in axes]))
    for j, label in enumerate(("box θ1 [V·s²/mm]", "box θ2 [V·s/mm]", "box d [V]")):
        rows.append((label, [f"[{a['box_min'][j]:.4g}, {a['box_max'][j]:.4g}]" for a in axes]))
    width = max(len(label) for label, _ in rows)
    cell = max(len(c) for _, cells in rows for c in cells)
    lines = [head, f"{'':{width}}  " + "  ".join(f"{'axis ' + str(a['axis']):>{cell}}" for a in axes)]
    lines += [f"{label:{width}}  " + "  ".join(f"{c:>{cell}}" for c in cells) for label, cells in rows]
    return "\n".join(lines)


def _run_identify(args: argparse.Namespace) -> int:
    from arcsync_core.identification import fit_trace

    t_s, measured_mm, command_v = _read_trace_csv(args.trace)
    result = fit_trace(t_s, measured_mm, command_v, command_limit_v=args.command_limit, min_speed_mm_s=args.min_speed)
    return _emit(result.summary(), args.json, format_identification)


def _run_tune(args: argparse.Namespace) -> int:
    if args.force and not args.write_config:
        raise ParameterError("--force: only with --write-config (it writes a config that failed its held-out check)")
    from server.config import load_config
    from server.tuning.cluster import check_scheduler, dask_client, describe
    from server.tuning.space import load_space

    cfg = load_config(args.config)
    space = load_space(args.space, args.config)
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    workers = args.workers or available_workers()
    data_dir = Path(cfg.server.data_dir)
    if not data_dir.is_absolute():
        data_dir = args.config.parent / data_dir
    from server.tuning.campaign import CampaignRequest, run_campaign
    from server.tuning.report import format_campaign
    from server.tuning.store import TuningStore

    request = CampaignRequest(
        args.config, space, args.budget, args.trials, args.seed, holdout=True, figure_dir=data_dir / "tuning"
    )
    bar: Any = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=args.budget, desc="tune", unit="eval", file=sys.stderr)

    def tick(done: int, budget: int) -> None:
        if bar is not None:
            bar.n = done
            bar.refresh()

    store = TuningStore(data_dir / "tuning.sqlite3")
    try:
        with dask_client(workers, args.scheduler) as client:
            summary = run_campaign(client, request, store, describe(workers, args.scheduler), tick)
    finally:
        if bar is not None:
            bar.close()
        store.close()
    if args.write_config:
        from server.tuning.write_config import holdout_failure, write_beside

        failed = holdout_failure(summary)
        summary["holdout_failure"] = failed
        # A tuned config that failed its own held-out check is not written (and the exit status
        # says so) unless --force, and then its header says what it failed.
        summary["passed"] = failed is None or args.force
        summary["written_config"] = None
        if summary["passed"]:
            header = (
                f"Tuned by `arcsync tune` campaign {summary['campaign_id']} (space {args.space}, seed {args.seed}, "
                f"budget {args.budget}, {args.trials} trials):\n{', '.join(summary['best']['point'])} set from its "
                f"best point; everything else as in {args.config.name}."
            )
            if failed is not None:
                header += f"\nWRITTEN WITH --force THOUGH IT FAILED ITS HELD-OUT CHECK: {failed}."
            summary["written_config"] = str(
                write_beside(args.config, summary["best"]["point"], summary["campaign_id"], header)
            )
        else:
            print(f"arcsync: tune: no config written: {failed} (--force writes it anyway)", file=sys.stderr)
    return _emit(summary, args.json, format_campaign)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``arcsync`` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "simulate":
            return _run_simulate(args)
        if args.command == "serve":
            return _run_serve(args)
        if args.command == "identify":
            return _run_identify(args)
        if args.command == "tune":
            return _run_tune(args)
        return _run_bench(args)
    except ArcsyncError as exc:
        print(f"arcsync: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
