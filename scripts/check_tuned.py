"""ARC against PID with a config's own gains on every family of a tune space, held-out seeds:
``python scripts/check_tuned.py --config configs/reference.yaml --space configs/tune-reference.yaml
--seed 3 [--trials N]``.

The check issue 14 asks for once the tuned gains are shipped: ARC no worse than PID on max
tracking and max sync error in every scenario of the tune space, on seeds no search used (the
held-out stream of ``--seed``, the campaign's seed).  Trials per family as the space's held-out
check (``holdout.trials``, a family's ``holdout_trials``), or ``--trials``.  Prints one line per
family and exits 1 if ARC loses anywhere.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from arcsync_core.tuning import holdout_seeds  # noqa: E402
from server.tuning.campaign import family_runs  # noqa: E402
from server.tuning.evaluate import holdout_family  # noqa: E402
from server.tuning.space import load_space  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, type=Path)
    parser.add_argument("--space", required=True, type=Path)
    parser.add_argument("--seed", required=True, type=int)
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    space = load_space(args.space, args.config)
    families = family_runs(space, 1, holdout=True)
    if args.trials is not None:
        families = tuple(replace(f, trials=args.trials) for f in families)
    seeds = holdout_seeds(args.seed, len(families))
    rows = []
    ok = True
    for family, seed in zip(families, seeds, strict=True):
        arc = holdout_family(family, None, "arc", seed)
        pid = holdout_family(family, None, "pid", seed)
        wins = bool(
            arc["finite"]
            and pid["finite"]
            and arc["max_tracking_error_mm"] <= pid["max_tracking_error_mm"]
            and arc["max_sync_error_mm"] <= pid["max_sync_error_mm"]
        )
        ok &= wins
        rows.append({"family": family.name, "trials": family.trials, "arc": arc, "pid": pid, "arc_no_worse": wins})
        if not args.json:
            print(
                f"{family.name:14} {family.trials:5} trials  max tracking ARC {arc.get('max_tracking_error_mm', 0):.4f}"
                f" PID {pid.get('max_tracking_error_mm', 0):.4f} mm, max sync ARC {arc.get('max_sync_error_mm', 0):.4f}"
                f" PID {pid.get('max_sync_error_mm', 0):.4f} mm, ARC estimates in box "
                f"{arc.get('estimates_in_bounds')}: {'ok' if wins else 'ARC LOSES'}",
                flush=True,
            )
    if args.json:
        json.dump(
            {"config": str(args.config), "space": str(args.space), "seed": args.seed, "families": rows}, sys.stdout
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
