"""Write the shipped trajectory examples of issue #15 (rfc/experiments/{,ur5_}{setpoint,lemniscate,
lissajous,waypoints,table}.toml and their CSVs): each kind on the SCARA (paper.toml's settings) and on
the UR5 (ur5.toml's). A run config cannot inherit another, so each is written out in full.

    python scripts/trajectory_examples.py      # rewrites the files
"""

from __future__ import annotations

import math
import re
from pathlib import Path

EXP = Path(__file__).resolve().parent.parent / "rfc" / "experiments"

KINDS = {
    "setpoint": ("a set-point: x_d -> x_c and held", lambda c, r: [
        "kind = \"setpoint\"", f"centre = {c}"]),
    "lemniscate": ("a lemniscate (figure eight) about x_c", lambda c, r: [
        "kind = \"lemniscate\"", f"centre = {c}", f"radius = {r * 8 / 7:.3g}   # half-width (V)",
        "omega = 0.3          # rad/s: period 20.9 s"]),
    "lissajous": ("a Lissajous figure 1:2 about x_c", lambda c, r: [
        "kind = \"lissajous\"", f"centre = {c}", f"amplitude = [{r * 6 / 7:.3g}, {r * 5 / 7:.3g}]   # V",
        "frequencies = [1, 2]", "omega = 0.2          # rad/s: period 31.4 s", "phase = 0.0"]),
    "waypoints": ("image waypoints with times (C², at rest at both ends), then held", lambda c, r: [
        "kind = \"waypoints\"",
        "points = [" + ", ".join(f"[{c[0] + a * r * 6 / 7:.3g}, {c[1] + b * r * 6 / 7:.3g}]"
                                 for a, b in ((0, 0), (1, 0), (1, 1), (-1, 1), (-1, -1), (0, 0))) + "]   # V",
        "times = [0.0, 6.0, 12.0, 22.0, 32.0, 40.0]   # s: duration 40 s, then the last point is held"]),
    "table": ("a closed curve from a CSV table of t, x_h, x_v (periodic, 30 s)", None),
}


def table_csv(c, r, path: Path) -> None:
    rows = ["t,x_h,x_v"]
    n, T = 60, 30.0
    for i in range(n + 1):
        t = T * i / n
        u = 2 * math.pi * i / n
        x = c[0] + r * (0.75 * math.cos(u) + 0.2 * math.cos(2 * u))
        y = c[1] + r * (0.75 * math.sin(u) - 0.2 * math.sin(2 * u))
        if i == n:
            x, y = float(rows[1].split(",")[1]), float(rows[1].split(",")[2])
        rows.append(f"{t:.6g},{x:.9f},{y:.9f}")
    path.write_text("# t (s), x_h (V), x_v (V): a closed curve, period 30 s (scripts/trajectory_examples.py)\n"
                    + "\n".join(rows) + "\n")


def main() -> None:
    paper = (EXP / "paper.toml").read_text()
    ur5 = (EXP / "ur5.toml").read_text()
    bases = {"": (paper, [3.12, 1.57], 0.7, "SCARA (paper.toml's settings)"),
             "ur5_": (ur5, [3.0, 1.5], 0.5, "UR5 (ur5.toml's settings)")}
    for prefix, (text, c, r, arm) in bases.items():
        for kind, (what, lines) in KINDS.items():
            name = f"{prefix}{kind}"
            if kind == "table":
                csv = f"{name}.csv"
                table_csv(c, r, EXP / csv)
                lines_ = ["kind = \"table\"", f"file = \"{csv}\"   # beside this file", "periodic = true",
                          f"centre = {c}   # x_c (V): the curve's middle (default: the first row)"]
            else:
                lines_ = lines(c, r)
            body = re.sub(r"\n\[trajectory\]\n(?:(?!\n\[).)*", "\n[trajectory]\n" + "\n".join(lines_) + "\n",
                          text, count=1, flags=re.S)
            body = re.sub(r"\n\[paper\]\n.*", "\n", body, flags=re.S)  # the paper's record stays in paper.toml
            body = re.sub(r'^name = ".*"', f'name = "{name}"', body, count=1, flags=re.M)
            body = re.sub(r'^description = ".*"', f'description = "{arm}: {what}"', body, count=1, flags=re.M)
            head = (f"# Trajectory kind \"{kind}\" on the {arm}, issue #15: written by "
                    "scripts/trajectory_examples.py\n# (a run config cannot inherit another); results in "
                    "docs/experiments/trajectories.md.\n")
            (EXP / f"{name}.toml").write_text(head + body.rstrip() + "\n")


if __name__ == "__main__":
    main()
