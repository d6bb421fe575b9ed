"""The exception types of rfc.

Every error says what was wrong, the offending value, and what to do about it.
All derive from :class:`RfcError`, so ``except rfc.RfcError`` catches them all.
"""

from __future__ import annotations

from typing import Any, Iterable


class RfcError(Exception):
    """Base class of every error raised by rfc."""


class ConfigError(RfcError, ValueError):
    """A configuration value is unknown, of the wrong type, or out of range.

    Attributes: ``key`` (dotted path, e.g. ``"gains.k_p"``), ``value``, ``allowed``.
    """

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"config key '{key}' = {value!r} is not allowed: expected {allowed}")


class URDFError(RfcError, ValueError):
    """A URDF could not be read; the message carries the parser's own reason."""


class FrameNotFoundError(RfcError, KeyError):
    """A frame name does not exist in the model; the message lists those that do."""

    def __init__(self, name: str, available: Iterable[str], what: str = "frame"):
        self.name = name
        self.available = list(available)
        super().__init__(
            f"{what} '{name}' not found; the model has: " + ", ".join(self.available)
        )

    def __str__(self) -> str:  # KeyError would repr() the message
        return self.args[0]


class SingularJacobianError(RfcError, ArithmeticError):
    """The estimated image Jacobian J_hat lost rank (precondition P4)."""


class DepthEstimateError(RfcError, ArithmeticError):
    """The estimated depth Z_hat is not positive (precondition P4)."""


class TorqueLimitError(RfcError, ArithmeticError):
    """A control step's torque is not finite or exceeds ``sim.torque_limit_factor`` × the URDF's
    effort limit (issue #16): the controller refuses the step instead of returning it.
    ``t``: the time of the step (s)."""

    def __init__(self, message: str, t: float | None = None):
        self.t = t
        super().__init__(message)


class MeasurementError(RfcError, ValueError):
    """A measurement handed to :meth:`rfc.controller.RegionalController.step` that no sensor can give
    (not finite, or outside the sensor's bounds): refused before any state changes (issue #16).
    ``key``: which field ("measurement.x" or "measurement.x_dot"); ``value``; ``t`` (s)."""

    def __init__(self, message: str, key: str = "", value: Any = None, t: float | None = None):
        self.key, self.value, self.t = key, value, t
        super().__init__(message)


class DivergenceError(RfcError, RuntimeError):
    """The closed loop produced NaN or an exploding state.

    ``result`` holds everything logged up to the failing step (a
    :class:`rfc.simulation.Result`), so nothing is lost.
    """

    def __init__(self, message: str, result: Any = None):
        self.result = result
        super().__init__(message)


class InfeasibleError(RfcError, ValueError):
    """The pre-flight (:mod:`rfc.preflight`) found a design that cannot work; nothing was simulated.

    ``findings`` is a list of (check, the conflicting numbers, one change that fixes it).
    """

    def __init__(self, findings):
        self.findings = list(findings)
        parts = [f"{c}: {m}" + ("" if not f else f" Fix: {f}" if m.rstrip()[-1:] in ".!?" else f". Fix: {f}")
                 for c, m, f in self.findings]
        super().__init__("the pre-flight found the design infeasible, nothing was simulated: " + " | ".join(parts))


class OutputError(RfcError):
    """A run's output location cannot be written (or a file in it could not be).

    Attributes: ``path`` (the folder or file) and ``reason`` (the operating
    system's words, e.g. "Permission denied", or rfc's own).
    """

    def __init__(self, path: Any, reason: str, hint: str = ""):
        self.path, self.reason = str(path), reason
        super().__init__(f"cannot write '{self.path}': {reason}" + (f"; {hint}" if hint else ""))


class IncompleteRunError(RfcError):
    """A folder is not a complete run (interrupted, killed, or not a run at all).

    Attribute ``folder``; the message says what is missing.
    """

    def __init__(self, folder: Any, reason: str):
        self.folder = str(folder)
        super().__init__(f"'{self.folder}' is not a run folder rfc can open: {reason}")


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM arrived; ``signum`` says which.

    A subclass of KeyboardInterrupt (not of :class:`RfcError`), so that code that
    cleans up on Ctrl-C cleans up on SIGTERM too. ``removed`` lists the partial
    folders that were deleted on the way out.
    """

    def __init__(self, signum: int):
        self.signum = signum
        self.removed: list[str] = []
        super().__init__(signum)


def interrupt_cause(exc: BaseException | None) -> KeyboardInterrupt | None:
    """The Ctrl-C / SIGTERM behind ``exc``, or None.

    Python wraps an exception raised inside some hooks: a signal whose handler
    raises :class:`Interrupted` while a class body runs ``__set_name__`` (e.g.
    while matplotlib imports its axes lazily during a save) surfaces as
    ``RuntimeError("Error calling __set_name__ ...")`` with the interrupt as its
    ``__cause__``. Walks ``__cause__`` and ``__context__`` (cycle-safe).
    """
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


class LoopFallback(UserWarning):
    """``sim.loop = "compiled"`` was asked for a run the compiled loop cannot take (:func:`rfc.compiled.ineligible`
    says why): it runs on the Python loop, the reference, with the same results, slower. Once per reason a process;
    ``"auto"`` falls back silently."""
