"""A campaign's results as distributions: p50/p95/max of every metrics cell, and plots.

Cells are those of metrics.json (``rms`` and ``max`` of X … zeta2, metres and degrees).
Percentiles are over the runs that finished; runs that failed are counted and listed.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt
import numpy as np

from tools.scenario import CELLS, Scenario

__all__ = ["STATISTICS", "summarise", "write_report"]

STATISTICS = ("p50", "p95", "max")
KINDS = ("rms", "max")


def summarise(records: list[dict]) -> dict:
    """{"runs", "finished", "outcomes", "failed": [(index, error)], "goal",
    kind: {cell: {p50, p95, max}}}: the statistics are over the runs flown to the end (a
    run that ended in a failsafe or lost the vehicle has no cells: tools/goals.py)."""
    finished = [r["metrics"] for r in records if "metrics" in r]
    flown = [m for m in finished if m.get("outcome", "flown") == "flown"]
    summary: dict = {
        "runs": len(records),
        "finished": len(finished),
        "outcomes": {
            kind: sum(m.get("outcome", "flown") == kind for m in finished)
            for kind in ("flown", "failsafe", "lost")
        },
        "failed": [{"index": r["index"], "error": r["error"]} for r in records if "error" in r],
        "goal": finished[0]["goal"]["rms"] if finished and "goal" in finished[0] else {},
    }
    for kind in KINDS:
        summary[kind] = {}
        for cell in CELLS:
            values = np.array([m[kind][cell] for m in flown])
            summary[kind][cell] = (
                dict.fromkeys(STATISTICS, float("nan"))
                if not len(values)
                else {
                    "p50": float(np.percentile(values, 50)),
                    "p95": float(np.percentile(values, 95)),
                    "max": float(values.max()),
                }
            )
    rtf = [m["real_time_factor"] for m in flown]
    summary["real_time_factor_p50"] = float(np.median(rtf)) if rtf else float("nan")
    return summary


def _markdown(summary: dict, scenario: Scenario) -> str:
    paper = scenario.paper
    counts = summary["outcomes"]
    goal = summary["goal"]
    lines = [
        f"scenario {scenario.name}: {summary['finished']} of {summary['runs']} runs finished — "
        f"{counts['flown']} flown to the end, {counts['failsafe']} failsafe, "
        f"{counts['lost']} lost (m, deg; goal = the run's RMS goal, ✓ where every flown run "
        "meets it; paper = the paper's table)",
        "",
        "| cell | " + " | ".join(f"{k} {s}" for k in KINDS for s in STATISTICS)
        + " | rms goal | paper rms | paper max |",
        "|---|" + "---:|" * (len(KINDS) * len(STATISTICS) + 3),
    ]  # fmt: skip
    for cell in CELLS:
        values = [summary[k][cell][s] for k in KINDS for s in STATISTICS]
        refs = [getattr(paper, k).get(cell) if paper else None for k in KINDS]
        target = goal.get(cell)
        if target is None:
            goal_text = "—"
        else:
            met = counts["flown"] == summary["runs"] and summary["rms"][cell]["max"] <= target
            goal_text = f"{target:.3f} {'✓' if met else '✗'}"
        lines.append(
            f"| {cell} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {goal_text} | "
            + " | ".join("—" if r is None else f"{r:.3f}" for r in refs) + " |"
        )  # fmt: skip
    for f in summary["failed"]:
        lines.append(f"\nrun {f['index']} failed: {f['error']}")
    return "\n".join(lines)


def _write_csv(summary: dict, path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["cell", *(f"{k}_{s}" for k in KINDS for s in STATISTICS)])
        for cell in CELLS:
            writer.writerow([cell, *(summary[k][cell][s] for k in KINDS for s in STATISTICS)])


def _plot(records: list[dict], scenario: Scenario, kind: str, path: Path) -> None:
    """One histogram per cell, with p50 and p95 and, where it has one, the paper's value."""
    flown = [
        r["metrics"] for r in records
        if "metrics" in r and r["metrics"].get("outcome", "flown") == "flown"
    ]  # fmt: skip
    paper = getattr(scenario.paper, kind, {}) if scenario.paper else {}
    fig, axes = plt.subplots(3, 4, figsize=(14, 9))
    for ax, cell in zip(axes.flat, CELLS, strict=False):
        values = np.array([m[kind][cell] for m in flown])
        ax.hist(values, bins=max(5, min(30, len(values) // 3)), color="tab:blue", alpha=0.7)
        for q, style in ((50, "-"), (95, "--")):
            ax.axvline(np.percentile(values, q), color="k", ls=style, lw=1, label=f"p{q}")
        if cell in paper:
            ax.axvline(paper[cell], color="tab:red", lw=1.5, label="paper")
        ax.set_title(
            f"{kind} {cell} [{'m' if cell in ('X', 'Y', 'Z', 'Xe', 'Ye', 'Ze') else 'deg'}]"
        )
    axes.flat[0].legend(fontsize=7)
    axes.flat[-1].set_axis_off()
    fig.suptitle(f"scenario {scenario.name}: {kind} errors over {len(flown)} runs")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(records: list[dict], scenario: Scenario, out: Path, figures: bool = True) -> str:
    """summary.json, summary.md, summary.csv and plots/{rms,max}.png; returns the table."""
    summary = summarise(records)
    table = _markdown(summary, scenario)
    (out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    (out / "summary.md").write_text(table + "\n", encoding="utf-8")
    _write_csv(summary, out / "summary.csv")
    if figures and summary["finished"]:
        (out / "plots").mkdir(exist_ok=True)
        for kind in KINDS:
            _plot(records, scenario, kind, out / "plots" / f"{kind}.png")
    return table
