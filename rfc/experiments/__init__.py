"""Named, reproducible experiments and the one-call Python API.

* :func:`run` runs any experiment config (a path, TOML text or a validated dict),
  writes its folder and returns ``(result, summary, folder)``.
* :func:`paper_config` is the paper's experiment shipped with the package
  (``paper.toml`` beside this file); :data:`COMPARISONS` are the variants that
  ``rfc paper --compare`` and ``rfc run CONFIG --compare`` run beside it, and
  :func:`run_comparison` runs them for any config.
* :func:`shipped` names the shipped experiments (``paper``, ``rolled_camera``, ``ur5``).
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Callable

from .. import config as _config

PAPER_TOML = Path(str(resources.files(__package__) / "paper.toml"))
ROLLED_TOML = Path(str(resources.files(__package__) / "rolled_camera.toml"))


def shipped(name: str) -> Path:
    """The path of a shipped experiment TOML by name (``"paper"``, ``"rolled_camera"``, ``"ur5"``)."""
    from ..errors import ConfigError

    p = Path(str(resources.files(__package__) / f"{name}.toml"))
    if not p.is_file():
        names = sorted(q.stem for q in Path(str(resources.files(__package__))).glob("*.toml"))
        raise ConfigError("experiment", name, "a shipped experiment: " + ", ".join(names))
    return p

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


#: what :func:`simulate` prints (stderr) before its first kernel call when numba's cache is cold
COMPILE_NOTICE = ("[rfc] compiling the control kernels, first run only (numba caches them; 1-4 min on 2 cores by the "
                  "machine's load, then runs start at once)")
#: the kernels ``rfc check`` (the pre-flight alone) compiles first: the law's, which the pre-flight's own steps call
#: (with the regions', regressors' and trajectory's callees), and P2's Gauss-Newton chains
CHECK_KERNELS = ("rfc.law.control_step_pre", "rfc.design._gn_chains")


#: the modules whose kernels a run calls first: rfc.simulation's step kernels, whose compilation
#: takes in the controller's, the regions' and the camera's (numba compiles what they call with them)
#: the kernels every run calls first: the loop's fused camera + controller kernel and the Pinocchio
#: plant's Euler step (rfc.plants since the plant is an object, issue #15); their callees compile with them
KERNELS = ("rfc.simulation._sense_and_pre", "rfc.plants._euler", "rfc.compiled.loop_kernel",
           "rfc.simulation._scatter_rows", "rfc.design._gn_chains")

#: the kernels of :data:`KERNELS` that only one plant calls (``sim.plant``): the MuJoCo plant never
#: calls the Pinocchio plant's Euler step, so a sweep on it must not announce a compile every run
PLANT_KERNELS = {"rfc.plants._euler": "pinocchio", "rfc.compiled.loop_kernel": "pinocchio"}
#: kernels a run calls only when the native build exists (``sim.loop = "auto"``: the compiled loop, issue #19)
NATIVE_KERNELS = frozenset({"rfc.compiled.loop_kernel", "rfc.design._gn_chains"})  # _gn_chains: the pre-flight's P2
#: kernels only the Python loop calls: a run on the compiled loop (the native build, the Pinocchio plant, ``sim.loop``
#: not "python") never compiles them, since the seek's steps run in the compiled kernel too (issue #19), and since
#: sweep19d's caches no pre-flight check steps the Python loop either (so a fresh install that only ever runs compiled
#: would otherwise announce the fused Python kernel before every run)
PYTHON_LOOP_KERNELS = frozenset({"rfc.plants._euler", "rfc.simulation._sense_and_pre"})
#: ... and the compiled loop's own kernel, which a run with ``sim.loop = "python"`` never calls
COMPILED_LOOP_KERNELS = frozenset({"rfc.compiled.loop_kernel"})
#: the kernels a run with m > 1 markers (``tool.true_markers``) calls first instead of :data:`KERNELS`: the stacked law
#: (rfc/law_m.py, through rfc/markers.py) runs on the Python loop with the markers' sampling kernel, the law's two
#: halves and the Pinocchio plant's Euler step, never the m = 1 loop's fused or compiled kernels (a markers sweep
#: announced a compile before every run); their callees (law_m's feed-forward, projections, mirror factor, the
#: markers' states, the sensor's step) compile with them. Found by one markers run in an empty NUMBA_CACHE_DIR.
MARKER_KERNELS = ("rfc.simulation._sample_markers", "rfc.law_m.markers_pre", "rfc.law_m.markers_post",
                  "rfc.plants._euler", "rfc.design._gn_chains")
#: what ``rfc check`` compiles first for m > 1 markers: P2's Gauss-Newton chains (its pre-flight steps no law)
CHECK_MARKER_KERNELS = ("rfc.design._gn_chains",)


def marker_count(cfg) -> int:
    """m, the run's number of markers (``tool.true_markers``, 1 without them; as :func:`rfc.setup.build` counts)."""
    return len((cfg.get("tool") or {}).get("true_markers") or []) or 1


def cold_kernels(plant: str | None = None, loop: str | None = None, kernels=None, markers: int = 1) -> list[str]:
    """The names of the simulation's compiled kernels (numba, ``cache=True``) that the next run
    must compile first.

    A kernel of :data:`KERNELS` is cold when this process has not compiled it yet and
    numba's own cache index for it (``__pycache__/*.nbi`` or ``$NUMBA_CACHE_DIR``, read with
    numba's loader, which also checks that the source is unchanged) holds no compiled
    version. Empty when they are cached. Issue #17, item 7: the first run is otherwise
    silent for about 30 s. ``plant`` (``sim.plant``): leave out the kernels only another plant
    calls (:data:`PLANT_KERNELS`); ``None`` checks them all. ``loop`` (``sim.loop``): with "auto" or
    "compiled", the Pinocchio plant and the native build, leave out the Python loop's own kernels
    (:data:`PYTHON_LOOP_KERNELS`; a run the compiled loop cannot take, such as m > 1 markers, then compiles
    the small Euler step unannounced); ``None`` checks them all. ``kernels``: the names to check instead of
    :data:`KERNELS` (``rfc check`` passes :data:`CHECK_KERNELS`). ``markers`` (m, :func:`marker_count`): with m > 1
    the default names are :data:`MARKER_KERNELS` (such a run takes the Python loop whatever ``loop`` says).
    """
    import importlib

    try:
        from numba.core.registry import CPUDispatcher
    except ImportError:  # pragma: no cover - numba is a dependency
        return []
    cold = []
    compiled_loop = None
    if kernels is None:
        kernels = MARKER_KERNELS if markers > 1 else KERNELS
    for name in kernels:
        if plant is not None and PLANT_KERNELS.get(name, plant) != plant:
            continue  # a kernel this run's plant never calls
        if name in PYTHON_LOOP_KERNELS and loop in ("auto", "compiled") and plant == "pinocchio" and markers <= 1:
            if compiled_loop is None:
                from .. import native

                compiled_loop = native.cached_library() is not None
            if compiled_loop:
                continue  # the compiled loop runs every step (the seek's too) and never calls it
        if name in COMPILED_LOOP_KERNELS and loop == "python":
            continue
        if name in NATIVE_KERNELS:
            from .. import native

            if native.cached_library() is None:
                continue  # no native build: the run takes the Python loop, which never calls it
        mname, attr = name.rsplit(".", 1)
        obj = getattr(importlib.import_module(mname), attr)
        if not isinstance(obj, CPUDispatcher) or obj.signatures:  # compiled or loaded in this process already
            continue
        try:
            cached = obj._cache._cache_file._load_index()
        except Exception:  # noqa: BLE001 - an unreadable cache is a cold one
            cached = {}
        if not cached:
            cold.append(name)
    return cold


def simulate(cfg, duration: float | None = None, progress: Callable | None = None, quiet: bool = False,
             trajectory=None):
    """Pre-flight, build and run an experiment; returns ``(result, summary)``. Nothing is written.

    Unless ``quiet``, :data:`COMPILE_NOTICE` is printed on stderr first when
    :func:`cold_kernels` finds kernels to compile (the first run after an install or a
    change of the code).

    The pre-flight (:func:`rfc.preflight.check`) runs first: an infeasible design raises
    :class:`rfc.errors.InfeasibleError` before anything is simulated; its warnings go
    into ``summary["preflight"]``.

    A diverged run does not raise here: its partial result is returned and
    ``summary["diverged"]`` is true with the reason in ``summary["error"]``.

    ``trajectory``: a Python trajectory (any object of the protocol of :mod:`rfc.trajectory`, or a
    plain callable x_v(s) about ``trajectory.centre``) run instead of the config's ``[trajectory]``;
    ``summary["trajectory"]`` names it.
    """
    from ..errors import DivergenceError
    from ..preflight import check
    from ..results import summarize
    from ..setup import build
    from ..simulation import simulate as _simulate

    cfg = as_config(cfg)
    if not quiet and cold_kernels(cfg.get("sim", {}).get("plant", "pinocchio"), cfg.get("sim", {}).get("loop", "auto"),
                                  markers=marker_count(cfg)):
        import sys

        print(COMPILE_NOTICE, file=sys.stderr, flush=True)
    if trajectory is not None and duration is not None:  # an open-ended one spans the run actually simulated
        from ..trajectory import compile_trajectory

        trajectory = compile_trajectory(trajectory, max(float(duration), float(cfg["sim"]["duration"])),
                                        centre=cfg["trajectory"].get("centre"))
    report = check(cfg, trajectory)  # the pre-flight: InfeasibleError before anything is simulated
    report.raise_if_infeasible()
    setup = build(report.cfg, report.trajectory)
    setup.preflight = report.summary()
    try:
        result = _simulate(setup, duration=duration, progress=progress)
    except DivergenceError as exc:
        result = exc.result
    return result, summarize(result)


def save(folder: Path, result, summary: dict, figures: bool = True, scene: bool = True,
         full_log: bool = False) -> dict:
    """Write one run's files into ``folder``: config, log (decimated float32 unless ``full_log``)
    and summary first, then the figures, then the scene (issue #17, item 2).

    A figure or the scene that fails is skipped, named in a :class:`rfc.results.OutputWarning`
    and recorded in ``summary["output_failures"]`` (file name -> reason; summary.json is
    rewritten with it), so the run is never lost to its pictures. Returns that dict
    (empty when everything was written).
    """
    from ..results import note_output_failures, write_run

    write_run(folder, result, summary, full_log=full_log)
    failures: dict[str, str] = {}
    if figures:
        from ..plots import save_figures

        save_figures(result, folder, failures=failures)
    if scene:
        from ..plots import failure_text

        try:
            from ..viz import save_scene

            save_scene(result, folder)
        except Exception as exc:  # noqa: BLE001 - named in the summary and a warning; the run is kept
            failures["scene.html"] = failure_text(exc)
    note_output_failures(folder, summary, failures)
    return failures


def run(cfg, out: str | Path | None = None, duration: float | None = None, overwrite: bool = False,
        progress: Callable | None = None, figures: bool = True, scene: bool = True, full_log: bool = False,
        quiet: bool = False, trajectory=None):
    """Run an experiment and write its folder; returns ``(result, summary, folder)``.

    ``trajectory``: a Python trajectory instead of ``[trajectory]`` (:func:`simulate`).

    ``out`` is the run's folder (default ``runs/NAME-YYYYmmdd-HHMMSS``); an existing
    folder is refused unless ``overwrite``. A diverged run still writes what it
    logged, and its summary says why it stopped.
    """
    from ..results import RunFolder, new_run_dir

    cfg = as_config(cfg)
    target = Path(out) if out is not None else new_run_dir("runs", cfg["name"])
    rf = RunFolder(target, overwrite=overwrite)  # refuse before spending the time
    result, summary = simulate(cfg, duration=duration, progress=progress, quiet=quiet, trajectory=trajectory)
    with rf as tmp:
        save(tmp, result, summary, figures=figures, scene=scene, full_log=full_log)
    return result, summary, target


def run_comparison(cfg, out: str | Path | None = None, duration: float | None = None, overwrite: bool = False,
                   progress: Callable | None = None, scene: bool = True, names=None, log=None,
                   full_log: bool = False, quiet: bool = False):
    """Run ``cfg`` and the variants of :data:`COMPARISONS` from the same start; write one folder.

    The full method's run goes to the folder itself, each variant to
    ``compare/NAME/``, plus ``comparison.json``, ``comparison.md`` (a table) and
    ``comparison.png`` (the image errors of all variants overlaid). ``progress`` is
    called as ``progress(name)`` and must return a progress callback for that run
    (or ``None``). Returns ``(rows, folder)`` with rows name -> summary.
    """
    from ..plots import save_comparison
    from ..results import RunFolder, new_run_dir, write_json

    cfg = as_config(cfg)
    target = Path(out) if out is not None else new_run_dir("runs", cfg["name"])
    rf = RunFolder(target, overwrite=overwrite)
    rows, results, summaries = {}, {}, {}
    names = list(COMPARISONS) if names is None else list(names)
    with rf as tmp:
        for name in names:
            desc, changes = COMPARISONS[name]
            c = with_changes(cfg, changes)
            if name != "regional_adaptive":
                c["name"] = f"{cfg['name']}-{name}"
            result, summary = simulate(c, duration=duration, progress=progress(name) if progress else None,
                                       quiet=quiet)
            folder = tmp if name == "regional_adaptive" else tmp / "compare" / name
            save(folder, result, summary, figures=True, scene=(name == "regional_adaptive") and scene,
                 full_log=full_log)
            rows[name] = {"description": desc, **summary}
            results[name] = result
            summaries[name] = summary
            if log is not None:
                log(f"{name}: {desc}")
        if len(names) > 1:
            write_json(tmp / "comparison.json", rows)
            (tmp / "comparison.md").write_text(comparison_table(rows))
            try:
                save_comparison(results, tmp / "comparison.png", title=f"{cfg['name']}: image error of each variant")
            except Exception as exc:  # noqa: BLE001 - named in the main run's summary; nothing is lost
                from ..plots import failure_text
                from ..results import note_output_failures

                fail = {"comparison.png": failure_text(exc)}
                main = summaries.get("regional_adaptive")
                note_output_failures(tmp if main is not None else None, main if main is not None else {}, fail)
                if main is not None:
                    rows["regional_adaptive"]["output_failures"] = main["output_failures"]
    return rows, target


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def comparison_table(rows: dict) -> str:
    """A Markdown table of the comparison's numbers, one column per variant (image errors in the
    summaries' image unit, ``summary["unit"]``: V for the PSD, px for a pixel camera)."""
    unit = next((r.get("unit") for r in rows.values() if r.get("unit")), "V")
    fields = [("start outside view", "start_outside_view"), ("entered view (s)", "entered_view_s"),
              ("w reached 1 (s)", "w_reached_1_s"), (f"RMS error, first period ({unit})", "rms_error_first_period"),
              (f"RMS error, last period ({unit})", "rms_error_last_period"),
              (f"final \\|x - x_d\\| ({unit})", "final_error"),
              ("energy residual", "energy_residual"),
              ("max V increase / V(0)", "max_lyapunov_increase_relative"),
              ("final depth estimate (m)", "final_depth_estimate_m"), ("true depth (m)", "final_true_depth_m"),
              ("peak torque / limit", "peak_torque_fraction"), ("peak speed / limit", "peak_velocity_fraction"),
              ("stopped early", "diverged")]
    names = list(rows)
    out = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, key in fields:
        out.append(f"| {label} | " + " | ".join(_fmt(rows[n].get(key)) for n in names) + " |")
    out.append("")
    for n in names:
        out.append(f"- **{n}**: {rows[n]['description']}" + (f" — {rows[n]['error']}" if rows[n].get("error") else ""))
    return "\n".join(out) + "\n"
