"""Virtual patients: trial-level learners and joint-level patients (dynamics, impairment,
strength, spasticity, slacking, recovery, fatigue, sensors)."""

from asneeded.models.joint_patient import (
    DOFS,
    JointPatientParams,
    JointPatients,
    JointPatientState,
    jitter,
)
from asneeded.models.joint_presets import PRESETS, JointPreset, describe_preset, preset
from asneeded.models.trial_learner import PAPER_LEARNER, TrialLearnerParams

__all__ = [
    "DOFS",
    "PAPER_LEARNER",
    "PRESETS",
    "JointPatientParams",
    "JointPatientState",
    "JointPatients",
    "JointPreset",
    "TrialLearnerParams",
    "describe_preset",
    "jitter",
    "preset",
]
