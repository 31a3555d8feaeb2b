"""Virtual patients: trial-level learners, joint-level patients (dynamics, impairment,
strength, spasticity, slacking, recovery, fatigue, sensors) and populations of them."""

from asneeded.models.joint_patient import (
    DOFS,
    JointPatientParams,
    JointPatients,
    JointPatientState,
    jitter,
)
from asneeded.models.joint_presets import PRESETS, JointPreset, describe_preset, preset
from asneeded.models.population import (
    POPULATIONS,
    Cohort,
    PatientRecord,
    Population,
    draw_cohort,
    get_population,
)
from asneeded.models.trial_learner import PAPER_LEARNER, TrialLearnerParams

__all__ = [
    "DOFS",
    "PAPER_LEARNER",
    "POPULATIONS",
    "PRESETS",
    "Cohort",
    "JointPatientParams",
    "JointPatientState",
    "JointPatients",
    "JointPreset",
    "PatientRecord",
    "Population",
    "TrialLearnerParams",
    "describe_preset",
    "draw_cohort",
    "get_population",
    "jitter",
    "preset",
]
