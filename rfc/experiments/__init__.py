"""Named, reproducible experiments and the one-call Python API.

* :func:`run` runs any experiment config (a path, TOML text or a validated dict),
  writes its folder and returns ``(result, summary, folder)``.
* :func:`paper_config` is the paper's experiment shipped with the package
  (``paper.toml`` beside this file); :data:`COMPARISONS` are the variants that
  ``rfc paper --compare`` runs beside it.
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Callable

from .. import config as _config

PAPER_TOML = Path(str(resources.files(__package__) / "paper.toml"))

#: name -> (description, changes to the config) for ``rfc paper --compare``
COMPARISONS: dict[str, tuple[str, dict]] = {
    "regional_adaptive": ("the full method: regional feedback, all three adaptations", {}),
    "image_only": ("image feedback only (alpha_r = 0): no Cartesian pull outside the view",
                   {"gains": {"alpha_r": 0.0}}),
    "exact_kinematics_assumed": ("nominal tool and camera taken as exact (L_k = L_z = 0), as the dual "
                                 "task-space method [22] assumes", {"gains": {"L_k": 0.0, "L_z": 0.0}}),
    "no_adaptation": ("no adaptation at all (L_d = L_k = L_z = 0)",
                      {"gains": {"L_d": 0.0, "L_k": 0.0, "L_z": 0.0}}),
}


def paper_config() -> dict:
    """The paper's experiment, validated."""
    return _config.load(PAPER_TOML)


def with_changes(cfg: dict, changes: dict) -> dict:
    """A copy of a validated config with nested ``changes`` applied and re-validated."""
    out = copy.deepcopy(cfg)

    def merge(dst, src, prefix):
        for k, v in src.items():
            if isinstance(v, dict):
                merge(dst.setdefault(k, {}), v, prefix + k + ".")
            else:
                dst[k] = v

    merge(out, changes, "")
    extra = {k: v for k, v in out.items() if k.startswith("_")}
    clean = _config.validate({k: v for k, v in out.items() if not k.startswith("_")})
    clean.update(extra)
    return clean


def as_config(cfg) -> dict:
    """A path, TOML text or dict -> validated config."""
    if isinstance(cfg, dict):
        if "_source" in cfg:
            return cfg
        out = _config.validate(cfg)
        out["_source"] = ""
        return out
    if isinstance(cfg, Path) or (isinstance(cfg, str) and "\n" not in cfg and cfg.endswith(".toml")):
        return _config.load(cfg)
    return _config.loads(cfg)


def simulate(cfg, duration: float | None = None, progress: Callable | None = None):
    """Build and run an experiment; returns ``(result, summary)``. Nothing is written.

    A diverged run does not raise here: its partial result is returned and
    ``summary["diverged"]`` is true with the reason in ``summary["error"]``.
    """
    from ..errors import DivergenceError
    from ..results import summarize
    from ..setup import build
    from ..simulation import simulate as _simulate

    setup = build(as_config(cfg))
    try:
        result = _simulate(setup, duration=duration, progress=progress)
    except DivergenceError as exc:
        result = exc.result
    return result, summarize(result)


def save(folder: Path, result, summary: dict, figures: bool = True, scene: bool = True) -> None:
    """Write one run's files into ``folder``: config, log, summary, figures, scene."""
    from ..results import write_run

    write_run(folder, result, summary)
    if figures:
        from ..plots import save_figures

        save_figures(result, folder)
    if scene:
        from ..viz import save_scene

        save_scene(result, folder)


def run(cfg, out: str | Path | None = None, duration: float | None = None, overwrite: bool = False,
        progress: Callable | None = None, figures: bool = True, scene: bool = True):
    """Run an experiment and write its folder; returns ``(result, summary, folder)``.

    ``out`` is the run's folder (default ``runs/NAME-YYYYmmdd-HHMMSS``); an existing
    folder is refused unless ``overwrite``. A diverged run still writes what it
    logged, and its summary says why it stopped.
    """
    from ..results import RunFolder, new_run_dir

    cfg = as_config(cfg)
    target = Path(out) if out is not None else new_run_dir("runs", cfg["name"])
    rf = RunFolder(target, overwrite=overwrite)  # refuse before spending the time
    result, summary = simulate(cfg, duration=duration, progress=progress)
    with rf as tmp:
        save(tmp, result, summary, figures=figures, scene=scene)
    return result, summary, target
