"""Analysis layer: pure functions on recorded or simulated data."""

from asneeded.analysis.identification import (
    IdentificationError,
    LearnerFit,
    LearnerIdentifier,
    NotFittedError,
    identify_learner,
    read_step_csv,
)

__all__ = [
    "IdentificationError",
    "LearnerFit",
    "LearnerIdentifier",
    "NotFittedError",
    "identify_learner",
    "read_step_csv",
]
