"""Figures of a sweep: where it succeeds on the motion plane, and how often per swept key.

* ``success_map.png``: each run's tool-tip start on the motion plane (from its log),
  coloured by outcome, over the true camera's field-of-view footprint and the Cartesian
  box of the base config.
* ``success_by_axis.png``: the success rate (the spec's ``success`` outcomes) against
  each swept key, binned, with 95 % Wilson intervals and the number of runs per bin, over the realised
  draws (a skipped draw is no run: it is counted per bin, not as a failure).
* ``success_by_side.png`` (when ``start.side_deg`` is swept): the success rate by the
  start's side of the view in 30° sectors, one polar panel per ``start.elbow``, with the
  runs and the skipped draws (issue #16) per sector.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

OUTCOME_STYLE = {  # colour, marker, label
    "tracked": ("#1b9e77", "o", "tracked (RMS error, last period <= 0.2 % of the half-width: 0.01 V)"),
    "not_tracked": ("#e6ab02", "o", "entered the view, not tracked"),
    "too_short": ("#66a61e", "P", "in view, run too short to judge (< 1 period)"),
    "stalled": ("#e6ab02", "o", "stalled in view"),
    "left_view": ("#a6761d", "D", "left the view"),
    "never_entered": ("#7570b3", "s", "never entered the view"),
    "diverged": ("#d95f02", "^", "diverged"),
    "stopped": ("#e7298a", "v", "stopped by a guard"),
    "torque_limit": ("#e41a1c", "v", "stopped: torque above the limit"),
    "failed": ("#222222", "x", "failed (raised)"),
    "skipped": ("#bbbbbb", "x", "skipped (start out of reach or inside the true view)"),
}


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # the interval encloses p in exact arithmetic; in floats c + h came out 1e-16 below p = 1 (and
    # c - h above p = 0) for 77 of the n <= 200, and matplotlib refuses the negative error bar
    return min(p, max(0.0, c - h)), max(p, min(1.0, c + h))


def success_map(table, spec, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8.4, 5.2), dpi=150)
    try:
        from .setup import build

        from .sweep import plan

        s = build(plan(spec)[0].config)  # the nominal camera and the designed box are the same in every draw
        fp = s.camera_nominal.footprint(s.plane_point, s.plane_normal)[:, :2]
        ax.fill(fp[:, 0], fp[:, 1], color="#cfe3f5", alpha=0.6, lw=1.0, ec="#4a7fb0",
                label="nominal camera's view on the plane")
        c, hw = np.array(s.box.centre)[:2], np.array(s.box.half)[:2]
        ax.add_patch(plt.Rectangle(c - hw, *(2 * hw), fill=False, ls="--", ec="#555555", lw=0.9,
                                   label="Cartesian box as designed (first run)"))
    except Exception:  # noqa: BLE001 - the map is still useful without the base geometry
        pass
    has_xy = {"start_tip_x_m", "start_tip_y_m"} <= set(table.columns)
    n_drawn = 0
    for outcome, (colour, marker, label) in OUTCOME_STYLE.items():
        every = table[table["outcome"] == outcome]
        sel = every if has_xy else table.iloc[0:0]
        sel = sel[np.isfinite(sel["start_tip_x_m"].astype(float)) & np.isfinite(sel["start_tip_y_m"].astype(float))] \
            if len(sel) else sel
        if not len(every):
            continue
        n_drawn += len(sel)
        hidden = len(every) - len(sel)  # e.g. skipped draws: no start was realised, so no position to draw
        text = f"{label}: {len(every)}" + (f" ({hidden} without a start position, not drawn)" if hidden else "")
        ax.scatter(sel["start_tip_x_m"] if len(sel) else [], sel["start_tip_y_m"] if len(sel) else [], c=colour,
                   marker=marker, s=28, lw=1.2 if marker == "x" else 0.4, ec=None if marker == "x" else "white",
                   label=text, zorder=3)
    ax.set_xlabel("tool-tip start x (m)")
    ax.set_ylabel("tool-tip start y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3, alpha=0.5)
    title = f"{spec.name}: outcome by start position ({n_drawn} of {len(table)} draws drawn)"
    if n_drawn < len(table):
        title += f"\n{len(table) - n_drawn} draws have no start position and are not drawn (counted in the legend)"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)  # beside the map
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight", pad_inches=0.05)
    plt.close(fig)
    return path


def _numeric(values) -> np.ndarray | None:
    try:
        arr = np.array([float(v) for v in values])
    except (TypeError, ValueError):
        return None
    return arr


def bin_rates(success, realised, groups):
    """Per bin (centre, mask) of ``groups`` with a realised draw: its centre, the success rate over its realised
    draws, the Wilson interval's distances below and above the rate, the realised count and the skipped count."""
    xs, rate, lo, hi, ns, sk = [], [], [], [], [], []
    for centre, m in groups:
        k, cnt = int(success[m & realised].sum()), int((m & realised).sum())
        if cnt == 0:
            continue
        a, b = _wilson(k, cnt)
        xs.append(centre), rate.append(k / cnt), lo.append(k / cnt - a), hi.append(b - k / cnt), ns.append(cnt)
        sk.append(int((m & ~realised).sum()))
    return xs, rate, lo, hi, ns, sk


def key_distribution(spec, key: str):
    """The distribution a swept ``key`` was drawn from: its own, or for a sub-key of a compound draw
    ("tool.true_markers:rotate_deg" of an ``about_nominal`` draw) its parent's (a continuous draw: the sub-key's
    values are binned like a uniform's); None for a grid axis."""
    dist = spec.distributions.get(key)
    if dist is None and ":" in key:
        dist = spec.distributions.get(key.split(":", 1)[0])
    return dist


def axis_groups(raw, dist):
    """(groups [(centre, mask)], bar width or None for points, tick labels or None) of one panel of
    :func:`success_by_axis`: a continuous draw's numbers in equal-width bins (about √n of them, 2 to 10); a grid
    axis of numbers one point per value; anything else (a choice, text) one bar per distinct value."""
    x = _numeric(raw)
    distinct = sorted(set(map(str, raw)))
    continuous = dist is not None and next(iter(dist)) != "choice"
    if x is not None and continuous and np.nanmax(x) > np.nanmin(x):
        nb = int(np.clip(round(math.sqrt(len(x))), 2, 10))  # equal-width bins of the drawn values
        edges = np.linspace(np.nanmin(x), np.nanmax(x), nb + 1)
        idx = np.clip(np.digitize(x, edges[1:-1]), 0, nb - 1)
        centres = 0.5 * (edges[:-1] + edges[1:])
        return [(centres[b], idx == b) for b in range(nb)], (edges[1] - edges[0]) * 0.85, None
    if x is not None and dist is None:  # a grid axis of numbers: one point per value
        return [(v, x == v) for v in sorted(set(x.tolist()))], None, None
    return ([(i, np.array([str(r) == d for r in raw])) for i, d in enumerate(distinct)], 0.6, distinct)


def success_by_axis(table, spec, path: Path) -> Path:
    keys = [k for k in spec.swept if k in table.columns]
    n = max(1, len(keys))
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), dpi=150, squeeze=False)
    success = table["outcome"].isin(list(spec.success)).to_numpy()
    # a skipped draw could not be realised (its start is out of reach, ...): it is not a run, so it is neither a
    # success nor a failure of the law; each panel's rate is over the realised draws, its count of skipped beside
    realised = (table["outcome"] != "skipped").to_numpy()
    label = " or ".join(spec.success)
    for ax, key in zip(axes.flat, keys):
        raw = table[key].tolist()
        groups, width, ticks = axis_groups(raw, key_distribution(spec, key))
        if ticks is not None:
            ax.set_xticks(range(len(ticks)), ticks, rotation=30, fontsize=7)
        xs, rate, lo, hi, ns, sk = bin_rates(success, realised, groups)
        if width is None:
            ax.errorbar(xs, rate, yerr=[lo, hi], fmt="o-", color="#1b9e77", ms=4, capsize=3, lw=1.0)
        else:
            ax.bar(xs, rate, width=width, color="#1b9e77", alpha=0.8, yerr=[lo, hi], capsize=3,
                   error_kw={"lw": 0.8})
        for xi, ni in zip(xs, ns):  # along the top, clear of the bars and their intervals (skipped: the title's)
            ax.annotate(f"n={ni}", (xi, 1.0), xycoords=("data", "axes fraction"), textcoords="offset points",
                        xytext=(0, -9), ha="center", fontsize=6, color="#444444")
        ax.set_ylim(-0.02, 1.2)
        ax.set_yticks(np.linspace(0.0, 1.0, 6))
        ax.set_xlabel(key, fontsize=8)
        ax.set_ylabel(f"P({label})", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    if not keys:
        axes.flat[0].text(0.5, 0.5, "nothing swept", ha="center", va="center")
    n_sk = int((~realised).sum())
    fig.suptitle(f"{spec.name}: success rate per swept key over the {int(realised.sum())} realised draws"
                 + (f" ({n_sk} skipped, left out)" if n_sk else "") + " (95 % Wilson intervals)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (2.9 * rows)))  # room for the title above the top row
    fig.savefig(path)
    plt.close(fig)
    return path


SIDE_SECTOR_DEG = 30.0


def side_sectors(table, success, sector_deg: float = SIDE_SECTOR_DEG) -> dict:
    """{elbow: [(sector start (deg), successes, runs, skipped), ...]} over ``start.side_deg`` (mod 360).

    Skipped draws are counted apart, not as runs; elbow "all" when ``start.elbow`` is not swept.
    """
    side = np.mod(table["start.side_deg"].astype(float).to_numpy(), 360.0)
    elbows = table["start.elbow"].astype(str).to_numpy() if "start.elbow" in table.columns else \
        np.array(["all"] * len(table))
    skipped = (table["outcome"] == "skipped").to_numpy()
    ok = table["outcome"].isin(list(success)).to_numpy()
    out = {}
    edges = np.arange(0.0, 360.0 + 1e-9, sector_deg)
    for e in sorted(set(elbows)):
        rows = []
        for lo in edges[:-1]:
            m = (elbows == e) & (side >= lo) & (side < lo + sector_deg)
            rows.append((float(lo), int((ok & m & ~skipped).sum()), int((m & ~skipped).sum()), int((m & skipped).sum())))
        out[e] = rows
    return out


def success_by_side(table, spec, path: Path) -> Path:
    sectors = side_sectors(table, spec.success)
    fig, axes = plt.subplots(1, len(sectors), figsize=(4.2 * len(sectors), 4.4), dpi=150,
                             subplot_kw={"projection": "polar"}, squeeze=False)
    width = math.radians(SIDE_SECTOR_DEG)
    for ax, (elbow, rows) in zip(axes.flat, sectors.items()):
        th = np.array([math.radians(lo) + width / 2 for lo, *_ in rows])
        k = np.array([r[1] for r in rows])
        n = np.array([r[2] for r in rows])
        sk = np.array([r[3] for r in rows])
        rate = np.where(n > 0, k / np.maximum(n, 1), 0.0)
        ax.bar(th, np.ones_like(th), width=width * 0.95, color="#eeeeee", ec="#cccccc", lw=0.5)
        ax.bar(th, rate, width=width * 0.95, color="#1b9e77", alpha=0.85)
        for t, ki, ni, si in zip(th, k, n, sk):
            ax.annotate(f"{ki}/{ni}" + (f"\n+{si} sk" if si else ""), (t, 1.18), ha="center", va="center", fontsize=6)
        ax.set_ylim(0, 1.3)
        ax.set_yticks([0.5, 1.0], ["50 %", "100 %"], fontsize=6)
        ax.tick_params(axis="x", labelsize=7)
        ax.set_title(f"elbow {elbow}: {int(k.sum())} of {int(n.sum())} {' or '.join(spec.success)}, "
                     f"{int(sk.sum())} skipped", fontsize=8)
    fig.suptitle(f"{spec.name}: success by the start's side of the view (deg from world x, "
                 f"{SIDE_SECTOR_DEG:g}° sectors; k/n runs, sk = skipped draws)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def save_figures(table, spec, folder: Path) -> list[Path]:
    """The figures of a sweep's table into ``folder``; returns their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = [success_map(table, spec, folder / "success_map.png"),
           success_by_axis(table, spec, folder / "success_by_axis.png")]
    if "start.side_deg" in table.columns and len(table):
        out.append(success_by_side(table, spec, folder / "success_by_side.png"))
    return out


__all__ = ["save_figures", "success_map", "success_by_axis", "success_by_side", "side_sectors", "OUTCOME_STYLE"]
