"""The Markdown tables of a summary (:func:`.stats.summarise`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from analysis.navigation.closed_loop.config import POLICIES
from analysis.navigation.closed_loop.stats import targets

__all__ = ["cells_frame", "summary_markdown"]

#: Columns of the per-situation table: (metric, header, decimals).
TABLE: tuple[tuple[str, str, int], ...] = (
    ("exposure_high_risk_s", "exposure to high-risk [s]", 1),
    ("collisions", "collisions / episode", 2),
    ("collisions_ego_at_fault", "ego at fault / episode", 2),
    ("collisions_not_at_fault", "not at fault / episode", 2),
    ("emergency_s", "emergency [s]", 2),
    ("min_ttc_s", "min TTC [s] (cap 10)", 1),
    ("tet3_high_risk_s", "TET3 high-risk [s]", 2),
    ("tit3_high_risk_s2", "TIT3 high-risk [s²]", 2),
    ("time_within_dt_s", "within d_t of high-risk [s]", 1),
    ("max_drac_mps2", "max DRAC [m/s²]", 2),
    ("mean_speed_mps", "mean speed [m/s]", 2),
    ("lane_changes", "lane changes", 2),
    ("comfortable", "comfort pass rate", 2),
)

#: Paired comparisons shown: (policy, reference, what it measures).
PAIRS: tuple[tuple[str, str, str], ...] = (
    ("tdbm-online", "autonovi", "the method vs the baseline"),
    ("tdbm-online", "tdbm-blind", "identification (same cost, scores vs none)"),
    ("tdbm-blind", "autonovi", "the cost's shape (no identification)"),
    ("tdbm-oracle", "autonovi", "upper bound vs the baseline"),
    ("tdbm-oracle", "tdbm-blind", "upper bound of identification"),
)


def _f(v: Any, nd: int) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—"
    return f"{v:.{nd}f}"


def cells_frame(summary: dict[str, Any]) -> pd.DataFrame:
    """The per-cell means and intervals as a flat table (``summary.csv``)."""
    return pd.DataFrame(summary["cells"])


def summary_markdown(summary: dict[str, Any], *, header: str = "") -> str:
    """Per-situation tables, paired differences, oracle recovery, exposure shares, targets."""
    cells = {(c["situation"], c["policy"], c["metric"]): c for c in summary["cells"]}
    paired = {
        (c["situation"], c["policy"], c["reference"], c["metric"]): c for c in summary["paired"]
    }
    sits = sorted({c["situation"] for c in summary["cells"]})
    pols = [p for p in ("base", *POLICIES) if any(c["policy"] == p for c in summary["cells"])]
    lines = [header] if header else []
    lines.append("Mean over seeds [95 % bootstrap interval].\n")
    for sit in sits:
        lines.append(f"**Situation {sit}**\n")
        lines.append("| policy | seeds | " + " | ".join(h for _, h, _ in TABLE) + " |")
        lines.append("|---" * (len(TABLE) + 2) + "|")
        for p in pols:
            row = [p]
            n = None
            for m, _, nd in TABLE:
                c = cells.get((sit, p, m))
                if c is None:
                    row.append("—")
                    continue
                n = c["n"]
                row.append(f"{_f(c['mean'], nd)} [{_f(c['ci_low'], nd)}, {_f(c['ci_high'], nd)}]")
            if n is None:
                continue
            lines.append(f"| {row[0]} | {n} | " + " | ".join(row[1:]) + " |")
        lines.append("")
    for metric in ("exposure_high_risk_s", "exposure_all_s"):
        lines.extend(_paired_lines(paired, sits, metric))
    if summary["oracle_recovery"]:
        lines.append(
            "**Share of the oracle's exposure reduction that tdbm-online achieves** "
            "((ref − online) / (ref − oracle), of the means)\n"
        )
        lines.append("| situation | reference | recovery [95 % CI] |")
        lines.append("|---|---|---|")
        for r in summary["oracle_recovery"]:
            lines.append(
                f"| {r['situation']} | {r['reference']} | {_f(r['recovery'], 2)} "
                f"[{_f(r['ci_low'], 2)}, {_f(r['ci_high'], 2)}] |"
            )
        lines.append("")
    lines.append("**Seeds in which the ego is exposed** (exposure_high_risk_s > 0)\n")
    lines.append("| situation | " + " | ".join(pols) + " |")
    lines.append("|---" * (len(pols) + 1) + "|")
    ex = {(e["situation"], e["policy"]): e for e in summary["exposed"]}
    for sit in sits:
        vals = []
        for p in pols:
            e = ex.get((sit, p))
            vals.append("—" if e is None else f"{e['seeds_exposed']}/{e['n']}")
        lines.append(f"| {sit} | " + " | ".join(vals) + " |")
    lines.append("")
    lines.extend(_identification_lines(summary.get("identification", {})))
    tg = targets(summary)
    if tg:
        lines.append("**Targets (tdbm-online)**\n")
        lines.append("| situation | target | value | met |")
        lines.append("|---|---|---|---|")
        for t in tg:
            verdict = "met" if t["met"] else "NOT met"
            if not t.get("applies", True):
                verdict += " (does not apply: the oracle does not get there either)"
            lines.append(f"| {t['situation']} | {t['target']} | {_target_value(t)} | {verdict} |")
        lines.append("")
    return "\n".join(lines)


def _paired_lines(
    paired: dict[tuple[str, str, str, str], dict[str, Any]], sits: list[str], metric: str
) -> list[str]:
    """The table of :data:`PAIRS` for one metric: paired difference and relative change."""
    lines = [
        f"**Paired differences of {metric}** (policy − reference over the same "
        "seeds: mean [95 % CI]; relative change of the means [95 % CI])\n",
        "| situation | comparison | measures | n | difference [s] | relative change |",
        "|---|---|---|---|---|---|",
    ]
    for sit in sits:
        for p, ref, what in PAIRS:
            c = paired.get((sit, p, ref, metric))
            if c is None:
                continue
            rel = (
                f"{_f(100 * c['rel'], 0)} % [{_f(100 * c['rel_low'], 0)}, "
                f"{_f(100 * c['rel_high'], 0)}]"
                if np.isfinite(c["rel"])
                else "—"
            )
            lines.append(
                f"| {sit} | {p} − {ref} | {what} | {c['n']} | {_f(c['diff'], 2)} "
                f"[{_f(c['diff_low'], 2)}, {_f(c['diff_high'], 2)}] | {rel} |"
            )
    lines.append("")
    return lines


def _target_value(t: dict[str, Any]) -> str:
    """A target's number as the table shows it, by its ``unit`` (:func:`.stats.targets`)."""
    v, unit, ci = t["value"], t["unit"], t.get("ci")
    if unit == "count":
        return _f(v, 0)
    if unit == "share":
        return _f(100 * v, 1) + " %"
    shown = _f(v, 2) + (" s" if unit == "s" else "")
    return shown + (f" [{_f(ci[0], 2)}, {_f(ci[1], 2)}]" if ci else "")


def _identification_lines(ident: dict[str, Any]) -> list[str]:
    """The AUC of ρ (high-risk type against the others) by history, per situation."""
    rows = {k: v for k, v in ident.items() if "auc_by_history_s" in v}
    if not rows:
        return []
    hist = list(next(iter(rows.values()))["auc_by_history_s"])
    lines = [
        "**Identification online** (AUC of ρ, high-risk type against the others, in the "
        "tdbm-blind episodes, by seconds of history [95 % CI over episodes])\n",
        "| situation | " + " | ".join(f"{h} s" for h in hist) + " |",
        "|---" * (len(hist) + 1) + "|",
    ]
    for sit, v in sorted(rows.items()):
        cells = []
        for h in hist:
            a = v["auc_by_history_s"].get(h, {})
            cells.append(f"{_f(a.get('auc'), 2)} [{_f(a.get('low'), 2)}, {_f(a.get('high'), 2)}]")
        lines.append(f"| {sit} | " + " | ".join(cells) + " |")
    off = ident.get("offline_clips", {}).get("clip_auc")
    if off is not None:
        lines.append(f"\nOffline, on the study's own clips (in sample): AUC {_f(off, 3)}.")
    lines.append("")
    return lines
