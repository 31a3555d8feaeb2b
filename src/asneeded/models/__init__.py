"""Virtual patients: trial-level learners (and, later, joint dynamics, impairment, fatigue)."""

from asneeded.models.trial_learner import PAPER_LEARNER, TrialLearnerParams

__all__ = ["PAPER_LEARNER", "TrialLearnerParams"]
