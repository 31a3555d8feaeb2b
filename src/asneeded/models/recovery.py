"""What drives a virtual patient's recovery: a named, selectable hypothesis.

Recovery is the slow change of a virtual patient from today's impairment toward its recovered
values (strength, submovements, reaction time, spasticity; :mod:`asneeded.models.joint_patient`),
tracked by one level ρ in [0, 1]. *What* makes ρ grow is not known, and it decides a virtual
trial: a hypothesis that rewards what one controller makes the patient do confirms that
controller by construction. So it is a named hypothesis here, chosen per session
(:class:`asneeded.session.therapy.TherapyConfig`, ``asneeded session run --recovery NAME``) and
recorded in every session's manifest.

Every hypothesis uses one update (:func:`recovery_increment`): a *dose* d measured on the
patient's movement (or, for ``equal``, on the session), then

    ρ ← ρ + min(r · min(d, cap), 1) · (1 − ρ)

with r the patient's own ``recovery_rate`` (its capacity: recovery per reference movement at
ρ = 0, a patient parameter, so that patients differ) and the factor (1 − ρ) giving diminishing
returns. A dose of 1 is "one reference movement's worth", so the hypotheses share the patient's
rate and give recovery of the same order; they differ in what counts:

``work``  (the default, the model before hypotheses were named)
    d = W⁺ / W_ref per movement, W⁺ the patient's own positive voluntary work ∫ max(τ_vol θ̇, 0)
    dt and W_ref the patient's ``recovery_work_ref_j`` (the work of one healthy movement from
    the ROM centre). Use-dependent plasticity: active, effortful practice drives recovery.
    A robot that does the work lowers it, so AAN (which lets the patient do the work) beats ST
    (which carries the limb) *by construction*.
``repetitions``
    d = 1 per movement attempted (``completed_only``: per movement whose target the limb reached).
    Dose = number of repetitions, the quantity dose-response studies of upper-limb therapy count
    (e.g. Lang et al. 2009, "repetitions per session"). The group with more repetitions recovers
    more whatever they were like.
``effort``
    d = L / ``load_ref_s`` per movement, L = ∫ |τ_vol| / S dt the movement's contraction time at
    full-strength equivalent (the integral that also drives fatigue): time at high voluntary
    effort counts most. Intensity hypothesis: recovery follows how hard the patient works.
``error``
    d = e / ``error_ref`` per movement, e the RMS lag of the limb behind its plan as a fraction of
    the movement (the error that also drives slacking). Error-based learning as in Emken et al.
    (2007), where the internal model is updated in proportion to the error experienced
    (x_{i+1} = f x_i + g e_i): a robot that removes the error removes the learning.
``equal``
    d = 0 per movement and d = ``movements_per_minute`` × the minutes of therapy scheduled for the
    joint, once per session (at its end). Recovery is independent of what the controller did:
    with the same session length both groups' patients recover alike (the null hypothesis of a
    trial; the check that its statistics then find nothing at the nominal error rate).

The dose of one movement is capped at ``cap`` (default 2, as before: one very long movement is
not a session); the session dose of ``equal`` is not capped (it is a whole session).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from asneeded._validation import ParameterError

__all__ = ["RECOVERY_HYPOTHESES", "RecoveryModel", "parse_recovery", "recovery_increment"]

#: name -> (hypothesis in one line, the parameters it reads)
RECOVERY_HYPOTHESES: dict[str, tuple[str, tuple[str, ...]]] = {
    "work": ("positive voluntary work per movement (use-dependent; favours AAN by construction)",
             ("cap",)),
    "repetitions": ("movements attempted (or completed) per session", ("cap", "completed_only")),
    "effort": ("contraction time at full-strength equivalent per movement (intensity)",
               ("cap", "load_ref_s")),
    "error": ("movement error experienced (error-based learning, Emken et al. 2007)",
              ("cap", "error_ref")),
    "equal": ("a fixed dose per minute of scheduled therapy, whatever the controller did (null)",
              ("movements_per_minute",)),
}  # fmt: skip
_CODES = {name: float(i) for i, name in enumerate(RECOVERY_HYPOTHESES)}
K_WORK, K_REPS, K_EFFORT, K_ERROR, K_EQUAL = range(len(RECOVERY_HYPOTHESES))
# rows of the packed array the kernels read
R_KIND, R_CAP, R_COMPLETED, R_LOAD_REF, R_ERROR_REF, R_PER_MIN = range(6)


@dataclass(frozen=True)
class RecoveryModel:
    """A recovery hypothesis and its parameters (validated, immutable; see the module notes).

    Attributes:
        name: one of :data:`RECOVERY_HYPOTHESES` (work, repetitions, effort, error, equal).
        cap: the largest dose one movement counts, reference movements (2: as the work model
            always had, so that one very long movement is not a session).
        completed_only: ``repetitions``: count only the movements whose target the limb reached.
        load_ref_s: ``effort``: the contraction load (∫ |τ_vol|/S dt) that counts as one
            reference movement, s. Default 0.3 s: the mean load of an isci-moderate elbow
            movement, unassisted (0.29 s) and in training (AAN 0.27 s, ST 0.26 s; measured,
            docs/recovery.md), so one movement is about one reference movement.
        error_ref: ``error``: the lag, as a fraction of the movement, that counts as one
            reference movement. Default 0.01: the lag of an unassisted isci-moderate elbow
            movement (0.004-0.018 measured; in training AAN 0.06, ST 0.001: docs/recovery.md).
        movements_per_minute: ``equal``: reference movements' worth of recovery per minute of
            therapy scheduled for the joint. Default 6: the mean of what a 20-minute
            isci-moderate elbow session gives under ``work`` with AAN (7.7 per minute) and with
            ST (4.5; measured, docs/recovery.md), so that ``equal`` keeps the scale of recovery.
    """

    name: str = "work"
    cap: float = 2.0
    completed_only: bool = False
    load_ref_s: float = 0.3
    error_ref: float = 0.01
    movements_per_minute: float = 6.0

    def __post_init__(self) -> None:
        if self.name not in RECOVERY_HYPOTHESES:
            raise ParameterError(
                f"unknown recovery hypothesis {self.name!r}; choose one of "
                f"{', '.join(RECOVERY_HYPOTHESES)}"
            )
        if not isinstance(self.completed_only, bool):
            raise ParameterError(
                f"completed_only must be True or False, got {self.completed_only!r}"
            )
        for attr, unit in (
            ("cap", "reference movements"),
            ("load_ref_s", "s"),
            ("error_ref", "fraction of the movement"),
        ):
            v = getattr(self, attr)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not (math.isfinite(v) and v > 0)
            ):
                raise ParameterError(
                    f"recovery {attr} must be a finite number > 0 ({unit}), got {v!r}"
                )
        v = self.movements_per_minute
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not (math.isfinite(v) and v >= 0)
        ):
            raise ParameterError(
                f"recovery movements_per_minute must be a finite number >= 0 (reference movements "
                f"per minute of therapy), got {v!r}"
            )

    @property
    def hypothesis(self) -> str:
        """The hypothesis in one line."""
        return RECOVERY_HYPOTHESES[self.name][0]

    @property
    def parameters(self) -> dict[str, Any]:
        """The parameters this hypothesis reads (name -> value)."""
        return {k: getattr(self, k) for k in RECOVERY_HYPOTHESES[self.name][1]}

    def to_dict(self) -> dict[str, Any]:
        """What a session's manifest records: the hypothesis's name, what it says, its
        parameters (the key is not "name": the store refuses such keys as identifiers)."""
        return {"hypothesis": self.name, "says": self.hypothesis, "params": self.parameters}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RecoveryModel:
        """The model :meth:`to_dict` recorded."""
        return cls(name=data["hypothesis"], **dict(data.get("params") or {}))

    def describe(self) -> str:
        """One line for a terminal or a report: ``work (cap=2)``."""
        params = ", ".join(f"{k}={v:g}" if not isinstance(v, bool) else f"{k}={v}"
                           for k, v in self.parameters.items())  # fmt: skip
        return f"{self.name} ({params})" if params else self.name

    @property
    def per_session(self) -> bool:
        """True when the dose is given once per session (``equal``), not per movement."""
        return self.name == "equal"

    def packed(self) -> NDArray[np.float64]:
        """The parameters as the compiled kernels read them (rows R_*)."""
        return np.array(
            [
                _CODES[self.name],
                float(self.cap),
                1.0 if self.completed_only else 0.0,
                float(self.load_ref_s),
                float(self.error_ref),
                float(self.movements_per_minute),
            ]
        )


@njit(cache=True, inline="always", error_model="numpy")
def recovery_increment(rec, rate, work_ref, rho, work, reached, load, error, therapy_min, session):
    """The new ρ after one movement (``session`` False) or at a session's end (True).

    ``rec``: :meth:`RecoveryModel.packed`; ``rate``, ``work_ref``: the patient's recovery_rate
    (1/reference movement) and recovery_work_ref_j (J); the movement's record: ``work`` (J),
    ``reached`` (0 or 1), ``load`` (s), ``error`` (fraction of the movement); ``therapy_min``: the
    session's therapy minutes for this joint (read only at a session's end). ρ ← ρ + min(r · d,
    1) · (1 − ρ), d the hypothesis's dose (module notes).
    """
    kind = int(rec[R_KIND])
    if session:
        if kind != K_EQUAL:
            return rho
        dose = rec[R_PER_MIN] * max(therapy_min, 0.0)
    else:
        if kind == K_WORK:
            dose = max(work, 0.0) / work_ref
        elif kind == K_REPS:
            dose = reached if rec[R_COMPLETED] > 0.5 else 1.0
        elif kind == K_EFFORT:
            dose = max(load, 0.0) / rec[R_LOAD_REF]
        elif kind == K_ERROR:
            dose = max(error, 0.0) / rec[R_ERROR_REF]
        else:
            return rho  # equal: nothing per movement
        dose = min(dose, rec[R_CAP])
    return rho + min(rate * dose, 1.0) * (1.0 - rho)


def parse_recovery(text: str | None) -> RecoveryModel:
    """``--recovery NAME[:KEY=VALUE,...]`` as a RecoveryModel (ParameterError, listing the
    names or the hypothesis's parameters, when it is not one)."""
    if text is None:
        return RecoveryModel()
    name, _, rest = text.partition(":")
    name = name.strip()
    if name not in RECOVERY_HYPOTHESES:
        raise ParameterError(
            f"unknown --recovery {name!r}; the recovery hypotheses are "
            f"{', '.join(RECOVERY_HYPOTHESES)} (docs/recovery.md)"
        )
    allowed = RECOVERY_HYPOTHESES[name][1]
    kwargs: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or key not in allowed:
            raise ParameterError(
                f"--recovery {name}: {item!r} is not KEY=VALUE with KEY one of {', '.join(allowed)}"
            )
        if key == "completed_only":
            if value.strip().lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ParameterError(f"--recovery {name}: completed_only is true or false")
            kwargs[key] = value.strip().lower() in ("true", "1", "yes")
        else:
            try:
                kwargs[key] = float(value)
            except ValueError:
                raise ParameterError(
                    f"--recovery {name}: {key} must be a number, got {value.strip()!r}"
                ) from None
    return RecoveryModel(name=name, **kwargs)
