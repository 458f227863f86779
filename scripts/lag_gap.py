"""The CANopen gap offline: ARC with the drives' one-period command lag (and the machine's predictor)
against the sim HAL's undelayed plant, same config, same draws, at 500 and 250 Hz:
``python scripts/lag_gap.py --config configs/canopen-virtual.yaml [--trials 100] [--seed 0]``.

What ``arcsync bench canopen`` measures through real servers (its sim+lag condition is this lagged
plant), without the bus or the servers: the ratio lagged / undelayed of max tracking and max sync
error over ``--trials`` draws.  250 Hz gets bench canopen's ``RATE_TUNING``, as the bench does.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.bench.canopen import RATE_TUNING, RATES_HZ  # noqa: E402
from server.tuning.evaluate import FamilyRun, holdout_family  # noqa: E402
from server.tuning.gains import set_path  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, type=Path)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    base = yaml.safe_load(args.config.read_text(encoding="utf-8"))
    out = {}
    for rate in RATES_HZ:
        data = yaml.safe_load(yaml.safe_dump(base))
        set_path(data, "sample_period_s", 1.0 / rate)
        for dotted, value in RATE_TUNING.get(rate, {}).items():
            set_path(data, dotted, value)
        lagged = holdout_family(FamilyRun("lagged", data, args.trials, 1.0, 1), None, "arc", args.seed)
        direct = holdout_family(FamilyRun("direct", data, args.trials, 1.0, 0), None, "arc", args.seed)
        row = {"lagged": lagged, "undelayed": direct}
        for key in ("max_tracking_error_mm", "max_sync_error_mm", "rms_tracking_error_mm"):
            row[f"ratio_{key}"] = lagged[key] / direct[key] if lagged["finite"] and direct["finite"] else None
        out[f"{rate:g}"] = row
        print(
            f"{rate:g} Hz, {args.trials} trials: max tracking lagged {lagged['max_tracking_error_mm']:.4f} / "
            f"undelayed {direct['max_tracking_error_mm']:.4f} mm = {row['ratio_max_tracking_error_mm']:.3f}; "
            f"max sync {lagged['max_sync_error_mm']:.4f} / {direct['max_sync_error_mm']:.4f} mm = "
            f"{row['ratio_max_sync_error_mm']:.3f}; RMS tracking ratio {row['ratio_rms_tracking_error_mm']:.3f}",
            flush=True,
        )
    (ROOT / "out").mkdir(exist_ok=True)
    (ROOT / "out" / f"lag_gap-{args.config.stem}.json").write_text(json.dumps(out), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
