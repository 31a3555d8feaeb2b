"""What every tick-level controller shares: the trial it is asked to run and what it observes.

A controller works on two clocks (design.md, "Two time scales"): ``begin_trial(spec)`` before a
movement, ``step(observation) -> torque`` every tick, ``end_trial() -> summary`` after it (where
it learns), and ``state_dict()``/``load_state_dict()`` so its learned state carries from one
session to the next. Every controller serves N units (joints of virtual or real patients) at
once: every array has one entry per unit. Angles in rad, velocities in rad/s, torques in N·m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asneeded._validation import ParameterError, batch_array

__all__ = ["Controller", "Observation", "TrialSpec"]


@dataclass(frozen=True, init=False, eq=False)
class TrialSpec:
    """One point-to-point movement per unit.

    Attributes:
        start_rad, target_rad: where the movement starts and ends.
        outward: True for center→periphery, False for periphery→center (the AAN controller's
            trajectory recalculation is enabled by leading in both directions).
        rom_rad: amplitude of the unit's range of motion (max - min), > 0; error thresholds are
            fractions of it (Frullo et al. Table 2).
    """

    start_rad: NDArray[np.float64]
    target_rad: NDArray[np.float64]
    outward: NDArray[np.bool_]
    rom_rad: NDArray[np.float64]

    def __init__(
        self,
        start_rad: ArrayLike,
        target_rad: ArrayLike,
        outward: ArrayLike,
        rom_rad: ArrayLike,
        n: int | None = None,
    ) -> None:
        start = batch_array("start_rad", start_rad, n)
        n = n or start.size
        target = batch_array("target_rad", target_rad, n)
        start = batch_array("start_rad", start, n)
        rom = batch_array("rom_rad", rom_rad, n)
        if np.any(rom <= 0):
            raise ParameterError("rom_rad (range of motion amplitude) must be > 0")
        if np.any(target == start):
            raise ParameterError("target_rad must differ from start_rad: a movement has a length")
        out = np.broadcast_to(np.asarray(outward, dtype=bool), (n,)).copy()
        out.setflags(write=False)
        for name, value in (
            ("start_rad", start),
            ("target_rad", target),
            ("outward", out),
            ("rom_rad", rom),
        ):
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        """Number of units."""
        return int(self.start_rad.size)


@dataclass(frozen=True)
class Observation:
    """What a controller sees on one tick: the clock, the tick length and the joint state."""

    t_s: float
    position_rad: NDArray[np.float64]
    velocity_rad_s: NDArray[np.float64]
    dt_s: float = 1e-3


@runtime_checkable
class Controller(Protocol):
    """The controller interface of design.md, for N units at once."""

    def begin_trial(self, spec: TrialSpec) -> None:
        """Prepare the movement of every unit."""

    def step(self, obs: Observation) -> NDArray[np.float64]:
        """Torque (N·m) per unit for this tick."""

    def end_trial(self) -> dict[str, NDArray[Any]]:
        """Learn from the finished movement; return per-unit trial summaries."""

    def state_dict(self) -> dict[str, Any]:
        """The learned state, JSON-serializable."""

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`state_dict`."""


def as_units(name: str, value: ArrayLike, n: int) -> NDArray[np.float64]:
    """A finite float array of length n from a scalar or array (for per-tick inputs)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name} must have one value per unit ({n}), got shape {arr.shape}")
    return arr
