"""The session protocol of the MAHI Exo-II study (Frullo et al. sect. 2.3), as plain data.

Every session: set-up (about 5 minutes), then per DOF a range-of-motion calibration (the patient
moves to the comfortable extremes, robot unpowered), an evaluation block (point-to-point
movements between the center, midway between the extremes, and the two periphery targets, robot
unpowered), then training: repetitions per DOF until the session budget (90 minutes) runs out.
The repetition count starts from the previous session's final value and grows while time allows.

Choices the paper leaves open (parameters of :class:`ProtocolParams`): a repetition is one
point-to-point movement (alternately center→periphery and periphery→center, the periphery
alternating between the two extremes); the evaluation block is ``evaluation_round_trips`` round
trips to each periphery target; the training time is shared equally by the DOFs; each movement
costs its duration plus ``inter_trial_s`` of rest.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from asneeded._validation import ParameterError

__all__ = ["DOFS", "Movement", "ProtocolParams", "evaluation_movements", "training_movements"]

#: The MAHI Exo-II's four DOFs as the paper trains them.
DOFS = ("elbow", "forearm", "wrist-fe", "wrist-rud")
#: The longest session budget, minutes: a working day (the paper's sessions are 90 minutes;
#: more is a typo, and a run that long could not be watched).
MAX_SESSION_MINUTES = 480.0


@dataclass(frozen=True)
class ProtocolParams:
    """Session budget and block sizes (minutes and seconds as named)."""

    session_minutes: float = 90.0
    setup_minutes: float = 5.0
    evaluation_round_trips: int = 2
    inter_trial_s: float = 1.0
    calibration_s: float = 4.0
    periphery_fraction: float = 1.0

    def __post_init__(self) -> None:
        if not (
            np.isfinite(self.session_minutes) and 0 < self.session_minutes <= MAX_SESSION_MINUTES
        ):
            raise ParameterError(
                f"session_minutes must be > 0 and at most {MAX_SESSION_MINUTES:g}, "
                f"got {self.session_minutes!r}"
            )
        if not 0 <= self.setup_minutes < self.session_minutes:
            raise ParameterError("setup_minutes must be >= 0 and shorter than the session")
        if self.evaluation_round_trips < 0 or self.inter_trial_s < 0 or self.calibration_s <= 0:
            raise ParameterError(
                "evaluation_round_trips and inter_trial_s must be >= 0, calibration_s > 0"
            )
        if not 0 < self.periphery_fraction <= 1:
            raise ParameterError("periphery_fraction must be in (0, 1] of the half range")

    @property
    def working_s(self) -> float:
        """Seconds left for calibration, evaluation and training after set-up."""
        return 60.0 * (self.session_minutes - self.setup_minutes)


@dataclass(frozen=True)
class Movement:
    """One point-to-point movement of one DOF (angles in rad)."""

    dof: str
    kind: str  # "calibration", "evaluation" or "training"
    start_rad: float
    target_rad: float
    outward: bool  # center→periphery


def _targets(rom_min: float, rom_max: float, fraction: float) -> tuple[float, float, float]:
    center = 0.5 * (rom_min + rom_max)
    half = 0.5 * (rom_max - rom_min) * fraction
    return center, center - half, center + half


def evaluation_movements(
    dof: str, rom_min: float, rom_max: float, params: ProtocolParams
) -> list[Movement]:
    """Center → periphery → center, to the upper then the lower target, round_trips times."""
    center, low, high = _targets(rom_min, rom_max, params.periphery_fraction)
    out: list[Movement] = []
    for _ in range(params.evaluation_round_trips):
        for edge in (high, low):
            out.append(Movement(dof, "evaluation", center, edge, True))
            out.append(Movement(dof, "evaluation", edge, center, False))
    return out


def training_movements(
    dof: str, rom_min: float, rom_max: float, params: ProtocolParams
) -> Iterator[Movement]:
    """An endless alternation of training movements; the runner stops when time runs out."""
    center, low, high = _targets(rom_min, rom_max, params.periphery_fraction)
    k = 0
    while True:
        edge = high if (k // 2) % 2 == 0 else low
        if k % 2 == 0:
            yield Movement(dof, "training", center, edge, True)
        else:
            yield Movement(dof, "training", edge, center, False)
        k += 1
