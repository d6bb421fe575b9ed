"""A run's numbers (``summary.json``) and its folder, written atomically.

A run folder holds the config it ran (``config.toml``), the log (``log.npz``),
``summary.json`` and the figures. It is assembled in a hidden temporary folder
beside the target and renamed into place at the end, so a folder either holds a
whole run or does not exist; an existing folder is never overwritten unless asked.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from . import __version__
from .errors import RfcError
from .monitor import V_TERMS, energy_balance, lyapunov, preconditions


def _rms_window(t, err, t0, t1):
    m = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    return float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else None


def _relative_change(theta: np.ndarray) -> float | None:
    """‖θ̂(T) − θ̂(0)‖ / ‖θ̂(0)‖ over a logged run: how far the adaptation moved."""
    if len(theta) < 2:
        return None
    n0 = float(np.linalg.norm(theta[0]))
    return float(np.linalg.norm(theta[-1] - theta[0]) / n0) if n0 > 0 else None


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=Path(__file__).parent,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def summarize(result) -> dict:
    """The summary of a run (keys as issue #2 names them), with V computed from the truth."""
    s = result.setup
    log = result.log
    cfg = s.cfg
    t = log["t"]
    seen = log["seen"] > 0
    V, terms = lyapunov(result)
    result.log["V"] = V
    result.log["V_terms"] = terms
    eb = energy_balance(result, V)
    err = np.linalg.norm(log["x"] - log["x_d"], axis=1)
    period = s.trajectory.period
    full = np.flatnonzero(seen & (log["w"] >= 1.0 - 1e-12))
    t_full = float(t[full[0]]) if full.size else None
    rms_first = _rms_window(t, err, t_full, t_full + period) if t_full is not None and t_full + period <= t[-1] + 1e-9 else None
    rms_last = _rms_window(t, err, t[-1] - period, t[-1]) if t_full is not None and t[-1] - period >= t_full else None
    dV = np.diff(V)
    known = s.known
    eff = known.effort_limit
    vel = known.velocity_limit
    p0 = s.plant.kinematics(s.q0)[0]
    start_out = s.camera.distance_outside_footprint(p0, s.plane_point, s.plane_normal)
    entered = float(t[np.flatnonzero(seen)[0]]) if seen.any() else None
    left = bool(entered is not None and np.any(~seen[np.flatnonzero(seen)[0]:]))
    mode = log["mode"].astype(int)
    finite = all(np.all(np.isfinite(log[k])) for k in ("q", "qd", "tau"))
    c = s.controller
    summary = {
        "name": cfg["name"],
        "start_outside_view": bool(not seen[0]) if len(seen) else None,
        "start_distance_outside_fov_m": float(start_out),
        "entered_view_s": entered,
        "left_view_after_entry": left,
        "w_reached_1_s": t_full,
        "rms_error_first_period_V": rms_first,
        "rms_error_last_period_V": rms_last,
        "final_error_V": float(err[-1]) if len(t) else None,
        "max_error_last_period_V": float(err[t >= t[-1] - period].max()) if rms_last is not None else None,
        "lyapunov_initial": float(V[0]) if len(V) else None,
        "lyapunov_final": float(V[-1]) if len(V) else None,
        "max_lyapunov_increase": float(dV.max()) if dV.size else 0.0,
        "max_lyapunov_increase_relative": float(dV.max() / V[0]) if dV.size and V[0] > 0 else None,
        "energy_residual": eb["energy_residual"],
        "energy_residual_max_step": eb["energy_residual_max_step"],
        "energy_dissipated": eb["dissipated"],
        "projection_energy": eb["projection_energy"],
        "euler_energy": eb["euler_energy"],
        "projected_steps": int(np.count_nonzero(np.any(log["proj_k"] != 0, axis=1) | np.any(log["proj_z"] != 0, axis=1))),
        "theta_relative_change": {key: _relative_change(log[key]) for key in ("theta_d", "theta_k", "theta_z")},
        "reference": cfg["controller"]["reference"],
        "clock_final_s": float(log["clock"][-1]) if len(t) else None,
        "fade_final": float(log["fade"][-1]) if len(t) else None,
        "lyapunov_terms_initial": dict(zip(V_TERMS, map(float, terms[0]))) if len(V) else {},
        "lyapunov_terms_final": dict(zip(V_TERMS, map(float, terms[-1]))) if len(V) else {},
        "final_depth_estimate_m": float(log["Z_hat"][seen][-1]) if seen.any() else None,
        "final_true_depth_m": float(log["Z"][-1]) if len(t) else None,
        "initial_depth_estimate_m": float(s.kin.Z_hat(s.q0, c.theta_z0)),
        "true_tool_length_m": float(np.linalg.norm(s.truth.tool_offset)),
        "nominal_tool_length_m": float(np.linalg.norm(cfg["tool"]["nominal_offset"])),
        "preconditions": preconditions(result),
        "peak_torque_fraction": float(np.max(np.abs(log["tau_cmd"]) / eff)) if len(t) else None,
        "peak_torque_fraction_per_joint": (np.max(np.abs(log["tau_cmd"]), axis=0) / eff).tolist() if len(t) else [],
        "peak_velocity_fraction": float(np.max(np.abs(log["qd"]) / vel)) if len(t) else None,
        "peak_velocity_fraction_per_joint": (np.max(np.abs(log["qd"]), axis=0) / vel).tolist() if len(t) else [],
        "saturation": bool(cfg["sim"]["saturate"]),
        "saturated_steps": int(np.sum(np.any(np.abs(log["tau_cmd"]) > eff, axis=1))) if cfg["sim"]["saturate"] else 0,
        "time_in_mode_s": {name: float(np.sum(mode == m) * cfg["sim"]["dt"] * cfg["sim"]["log_every"])
                           for m, name in ((0, "none"), (1, "cartesian_only"), (3, "both"), (2, "vision_only"))},
        "min_det_B": float(np.nanmin(log["det_B"])) if len(t) else None,
        "no_nan": bool(finite),
        "diverged": bool(result.error),
        "error": result.error,
        "sim_seconds": float(t[-1]) if len(t) else 0.0,
        "wall_seconds": float(result.wall_seconds),
        "steps": int(result.steps),
        "dt": cfg["sim"]["dt"],
        "base_parameters": {"dynamic": int(len(c.theta_d)), "kinematic": int(len(c.theta_k)),
                            "depth": int(len(c.theta_z))},
        "seed": cfg["sim"]["seed"],
        "rfc_version": __version__,
        "git_revision": git_revision(),
        "paper": cfg.get("paper", {}),
    }
    return summary


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, np.generic):
        return _clean(o.item())
    return o


def new_run_dir(parent: str | Path, name: str) -> Path:
    """A folder name under ``parent`` that does not exist yet: NAME-YYYYmmdd-HHMMSS[-k]."""
    parent = Path(parent)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    k = 0
    while True:
        p = parent / (f"{name}-{stamp}" + (f"-{k}" if k else ""))
        if not p.exists():
            return p
        k += 1


class RunFolder:
    """Context manager: files go to a temporary folder renamed to ``target`` on success.

    If ``target`` exists it is refused unless ``overwrite`` (then it is replaced only
    at the very end, when the new run is complete). On an exception the temporary
    folder is still moved into place (with whatever was written, e.g. a partial log
    of a diverged run) when ``keep_partial`` is set, else removed.
    """

    def __init__(self, target: str | Path, overwrite: bool = False, keep_partial: bool = True):
        self.target = Path(target)
        self.overwrite = overwrite
        self.keep_partial = keep_partial
        if self.target.exists() and not overwrite:
            raise RfcError(f"output folder '{self.target}' already exists; rfc never overwrites a run unasked: "
                           "choose another --out or pass --overwrite")

    def __enter__(self) -> Path:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-", dir=self.target.parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp makes it 0700; a run folder is an ordinary folder
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None and not self.keep_partial:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        if self.target.exists():
            if not self.overwrite:
                shutil.rmtree(self.tmp, ignore_errors=True)
                raise RfcError(f"output folder '{self.target}' appeared while the run was going; "
                               "the new run was not written")
            old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}")
            os.rename(self.target, old)
            os.rename(self.tmp, self.target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(self.tmp, self.target)
        return False


def write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_clean(obj), indent=2) + "\n")
    os.replace(tmp, path)


def config_text(cfg: dict) -> str:
    """The effective config (defaults filled in, overrides applied) as TOML."""
    import tomli_w

    head = f"# effective config of this run (rfc {__version__}); source: {cfg.get('_source') or '<in memory>'}\n"
    return head + tomli_w.dumps({k: v for k, v in cfg.items() if not k.startswith("_")})


def write_run(folder: Path, result, summary: dict) -> None:
    """config.toml, log.npz and summary.json of one run into ``folder`` (already temporary)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.toml").write_text(config_text(result.setup.cfg))
    np.savez_compressed(folder / "log.npz", **result.log)
    write_json(folder / "summary.json", summary)


class LoadedRun:
    """A run folder read back: ``setup`` (rebuilt from its config.toml), ``log``, ``summary``."""

    def __init__(self, folder: str | Path):
        from .config import load
        from .setup import build

        self.folder = Path(folder)
        missing = [f for f in ("config.toml", "log.npz", "summary.json") if not (self.folder / f).is_file()]
        if missing:
            raise RfcError(f"'{self.folder}' is not a run folder: missing {', '.join(missing)}")
        self.cfg = load(self.folder / "config.toml")
        self.setup = build(self.cfg)
        with np.load(self.folder / "log.npz") as z:
            self.log = {k: z[k] for k in z.files}
        self.summary = json.loads((self.folder / "summary.json").read_text())
