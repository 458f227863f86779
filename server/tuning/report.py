"""The readable report of a campaign: the best point, and the held-out figures side by side."""

from __future__ import annotations

import math
from typing import Any

ROWS = (
    ("max_tracking_error_mm", "max tracking [mm]", "{:.4f}"),
    ("max_sync_error_mm", "max sync [mm]", "{:.4f}"),
    ("rms_tracking_error_mm", "RMS tracking [mm]", "{:.4f}"),
    ("saturation_fraction", "time saturated [-]", "{:.4f}"),
    ("estimates_in_bounds", "estimates in box", "{}"),
)


def _cell(figures: dict[str, Any], key: str, fmt: str) -> str:
    if not figures.get("finite"):
        return "non-finite"
    value = figures.get(key)
    if value is None:
        return "-"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return fmt.format(value)


def format_campaign(summary: dict[str, Any]) -> str:
    best = summary["best"]
    lines = [
        f"campaign {summary['campaign_id']}: {summary['evaluated']} evaluations of {summary['trials']} trials "
        f"per family, seed {summary['seed']}, generations of {summary['generation']}, on {summary['cluster']}",
        f"record: {summary['db']}" + (f"; Pareto figure: {summary['figure']}" if summary["figure"] else ""),
        f"best: candidate {best['index']}, objective {best['value']:.4f}"
        + (f" (config's gains: {summary['baseline']['value']:.4f})" if summary["baseline"] else ""),
    ]
    lines += [f"  {name:22} {value:.4g}" for name, value in best["point"].items()]
    holdout = summary.get("holdout")
    if holdout:
        lines.append("\nheld-out check (seeds never used in the search): tuned ARC, the config's ARC, PID")
        for row in holdout["families"]:
            lines.append(f"\n{row['family']} ({row['trials']} trials)        tuned     config        pid")
            for key, label, fmt in ROWS:
                cells = [f"{_cell(row[c], key, fmt):>10}" for c in ("tuned", "config", "pid")]
                lines.append(f"  {label:22} " + " ".join(cells))
            lines.append(
                f"  tuned / config: tracking {row['tuned_vs_config_tracking']:.3f}, "
                f"sync {row['tuned_vs_config_sync']:.3f}; "
                f"tuned no worse than PID: {row['tuned_no_worse_than_pid']}"
            )
    if summary.get("written_config"):
        lines.append(f"\nwrote {summary['written_config']}")
    return "\n".join(lines)
