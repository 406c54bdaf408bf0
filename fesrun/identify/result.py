"""The result every fit returns."""

from __future__ import annotations

from dataclasses import dataclass, field

PASS2 = "pass 2: "      # how a method of the joint second pass begins (Identification.refine)


def is_pass2(method: str) -> bool:
    """True when a fit's ``method`` says the joint second pass made it (fatigue accounted for)."""
    return str(method).startswith(PASS2)


@dataclass
class FitResult:
    """Parameters of one parameter group and how well they fit.

    Attributes
    ----------
    group : str
        Parameter group (``recruitment``, ``passive``, ``torque_length``, ``activation``,
        ``pendulum``, ``torque_velocity``, ``fatigue``).
    params : dict of str to float
        Fitted values, subject-file names and units.
    rms : float
        Root-mean-square residual of the fit, in ``rms_unit``.
    rms_unit : str
    method : str
        How the values were obtained.
    steps : tuple of str
        Groups of the recorded steps the fit used.
    success : bool
    message : str
    warnings : list of str
        Things a researcher should look at (a value at a bound, a level at the ramp's top...).
    extra : dict
        Diagnostics: the points fitted, values of alternative methods, noise levels.
    """

    group: str
    params: dict
    rms: float
    rms_unit: str
    method: str = ""
    steps: tuple = ()
    success: bool = True
    message: str = ""
    warnings: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def as_record(self) -> dict:
        """Return a plain dict for the results file and the subject file's provenance."""
        return {"group": self.group, "params": {k: float(v) for k, v in self.params.items()},
                "rms": float(self.rms), "rms_unit": self.rms_unit, "method": self.method,
                "steps": list(self.steps), "success": self.success, "message": self.message,
                "warnings": list(self.warnings),
                "extra": {k: v for k, v in self.extra.items() if _is_plain(v)}}


def _is_plain(value) -> bool:
    if isinstance(value, (str, int, float, bool)) or value is None:
        return True
    if isinstance(value, (list, tuple)):
        return all(_is_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _is_plain(v) for k, v in value.items())
    return False


def rms(residual) -> float:
    """Return the root mean square of ``residual``."""
    import numpy as np
    r = np.asarray(residual, dtype=float)
    return float(np.sqrt(np.mean(r * r))) if r.size else float("nan")


def warn_at_bounds(fit: FitResult, values: dict, bounds: dict) -> None:
    """Add a warning to ``fit`` for each value within 0.1 % (of the range) of its search bound.

    A value at its bound is where the optimiser stopped, not what the data say: the record may
    not hold the information (a plant without fatigue, a protocol too short to fatigue it).
    """
    for name, value in values.items():
        lo, hi = bounds[name]
        span = hi - lo
        if value <= lo + 1e-3 * span or value >= hi - 1e-3 * span:
            edge = "lower" if value <= lo + 1e-3 * span else "upper"
            fit.warnings.append(f"{name} = {value:.4g} is at the {edge} bound of its search range "
                                f"[{lo:g}, {hi:g}]: the record does not pin it")
