"""Controllers: the trial-level Emken controller (and, later, the tick-level AAN controllers)."""

from asneeded.control.emken import (
    EmkenController,
    EmkenControllerParams,
    GainMode,
    StabilityReport,
    UnstableGainsError,
    optimal_gains,
    stability,
)

__all__ = [
    "EmkenController",
    "EmkenControllerParams",
    "GainMode",
    "StabilityReport",
    "UnstableGainsError",
    "optimal_gains",
    "stability",
]
