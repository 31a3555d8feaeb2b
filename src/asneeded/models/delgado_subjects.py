"""Virtual subjects for the elbow exoskeleton, after the five of Delgado & Yihun (2023), sect. 5.

Each is an elbow of the joint-level model (:mod:`asneeded.models.joint_patient`) in the
exoskeleton's posture, what its strapped-in arm adds (:class:`~asneeded.devices.elbow_exo.
StrappedArm`: shifting on the pad, guarding, sEMG amplitude), and how it attempts a flexion: how
far its own active range reaches (the subject aims at the top of the exercise or the end of its
active range, whichever comes first, and relaxes once there or after ``give_up_s`` of trying),
its effort at the first attempt (familiarization), and how quickly it tires. The paper reports
behaviour, not parameters: every number here is chosen to reproduce it and documented as such.

Posture (chosen): seated in a wheelchair, upper arm on the exoskeleton's arm holder roughly
horizontal, so the forearm is horizontal at 0° and the gravity torque falls as it flexes,
G cos θ (``hang_angle_deg`` −90°); relaxed forearm at 30° (passive rest angle).

Why the models differ (the resting behaviour during the ten passive training repetitions). The
accuracy of eq. 7 is the share of the training points inside ±2σ bands of quadratic boundary
curves. Gaussian pad noise alone gives about 95 % for anybody (it did for four subjects, which
shared one relaxed elbow: bit-identical models). What moves it is the shape of the resting cloud:

- a load that differs between the up and the down pass (hysteresis: velocity-dependent
  resistance) makes each segment two narrow bands, fewer points fall outside: above 95 % (s1);
- a resting curve the quadratic cannot follow (a sharp rise of the load where the passive tissue
  stiffens at the end of a range) puts whole stretches outside: well below 95 % (s2, s4);
- a resting load that drifts during the training (guarding that fades) widens and skews the
  early part of the cloud: below 95 % (s3, s5).

Per subject (paper, sect. 5.3 and 5.4), the mechanism, and its numbers (``numbers:`` is
:meth:`DelgadoSubject.numbers`, checked against the code by ``tests/test_delgado_subjects.py``):

delgado-s1
    SCI, general atrophy, limited active range and strength: completes the early attempts,
    struggles later; Table 1: 96.85 %; training effort "around 34 %". Mechanism: spastic
    elbow (velocity-dependent stretch reflex, above the 20°/s of the training): the pad load
    differs between the up and down passes (accuracy above 95 %); tires fast (fatigue);
    atrophied biceps whose sEMG at full activation is a few times the instrument's floor (the
    34 %: by construction, this gain was chosen for it).
    numbers: strength 4 / 3 N·m (flexion / extension); active range 75 ± 0°; spasticity of
    the extensors 0.7 N·m·s/rad; spasticity of the flexors 0.7 N·m·s/rad; spasticity above
    10°/s; fatigue at most 0.97; fatigue load constant 4 s; sEMG at full activation 0.03 mV
delgado-s2
    SCI, the most limited range of motion: the exoskeleton finishes 8 of 10; Table 1: 77.91 %.
    Mechanism: end-range stiffness (contracture) beyond 50°: in the last segment the pad load
    rises steeply, which the quadratic boundaries cannot follow; its own active range ends at
    48 ± 8° (some attempts reach 60°).
    numbers: strength 4 / 3 N·m (flexion / extension); active range 48 ± 8°; comfortable
    range up to 50°; end-range stiffness 40 N·m/rad
delgado-s3
    incomplete SCI: difficulties in the first one or two attempts, then alone, attributed to
    getting familiar with the exoskeleton; Table 1: 94.61 %. Mechanism: unfamiliarity, at rest
    and in the attempts: guarding (a flexor hold fading with a 10 s time constant) during the
    first training repetitions; little effort at the first attempt, rising as it lags.
    numbers: strength 5 / 4 N·m (flexion / extension); active range 75 ± 0°; first-attempt
    effort 2%; effort kept per attempt f_s 0.9; guarding 0.9 N·m
delgado-s4
    Duchenne muscular dystrophy, greatly reduced strength: never leaves the resting region,
    assisted in all ten, but engages the biceps; Table 1: 93.82 %. Mechanism: elbow flexion
    contracture (common in DMD): below 5° the tissue (the common elbow's end-range stiffness,
    10 N·m/rad) lifts the forearm off the pad, a kink at the bottom of the range; flexion
    strength below what the FSR can tell from rest.
    numbers: strength 0.05 / 0.05 N·m (flexion / extension); active range 75 ± 0°;
    comfortable range from 5°
delgado-s5
    incomplete SCI, "similar results as subject 3"; Table 1: 92.91 %. Mechanism: as s3, a
    stronger guarding at rest, a little more effort at the first attempt, quicker to rise.
    numbers: strength 4.5 / 4 N·m (flexion / extension); active range 75 ± 0°; first-attempt
    effort 3%; effort kept per attempt f_s 0.8; guarding 1.5 N·m

The accuracies these give, over seeds 0-4 (``asneeded exo subjects --seeds 0-4 --markdown``),
are in ``docs/delgado.md``; they come from the mechanisms' magnitudes, which were chosen with
the training data's accuracy in view (there is no accuracy parameter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from asneeded._validation import ParameterError
from asneeded.devices.elbow_exo import StrappedArm
from asneeded.models.joint_patient import JointPatientParams

__all__ = ["DELGADO_SUBJECTS", "DelgadoSubject", "get_subject", "subject_names"]


@dataclass(frozen=True)
class DelgadoSubject:
    """A virtual subject for the elbow exoskeleton.

    Attributes:
        name, summary: the preset's name and what it reproduces.
        params: the elbow (N = 1) in the exoskeleton's posture.
        active_range_deg, active_range_sd_deg: how far the subject's own flexion reaches, mean
            and trial-to-trial standard deviation, deg.
        initial_effort: effort at the first attempt (1 = full), in (0, 1].
        give_up_s: the subject relaxes after trying this long without reaching its aim, s.
        paper_takeovers: take-overs the paper reports in ten attempts, as it words them.
        paper_accuracy_pct: the model accuracy the paper reports (Table 1), %.
        arm: what the strapped-in arm adds at rest and in the sEMG (pad, guarding, sEMG gain).
        paper_training_effort_pct: the mean biceps effort of the training trials the paper
            states (sect. 5.4), % of AMC; None where the text gives no number.
    """

    name: str
    summary: str
    params: JointPatientParams
    active_range_deg: float
    active_range_sd_deg: float
    initial_effort: float
    give_up_s: float
    paper_takeovers: str
    paper_accuracy_pct: float
    arm: StrappedArm = field(default_factory=StrappedArm)
    paper_training_effort_pct: float | None = None

    def __post_init__(self) -> None:
        if self.params.n != 1 or self.params.dof[0] != "elbow":
            raise ParameterError("a Delgado subject is one elbow (N = 1)")
        if not (math.isfinite(self.active_range_deg) and self.active_range_deg > 0):
            raise ParameterError("active_range_deg must be > 0 deg")
        if not (math.isfinite(self.active_range_sd_deg) and self.active_range_sd_deg >= 0):
            raise ParameterError("active_range_sd_deg must be >= 0 deg")
        if not 0 < self.initial_effort <= 1:
            raise ParameterError("initial_effort must be in (0, 1]")
        if not (math.isfinite(self.give_up_s) and self.give_up_s > 0):
            raise ParameterError("give_up_s must be > 0 s")

    def numbers(self) -> str:
        """The subject's mechanisms as numbers, from its parameters (the module notes print
        this text, and a test checks that they do)."""
        p, arm, base_arm = self.params, self.arm, StrappedArm()
        parts = [
            f"strength {p.strength_pos_nm[0]:g} / {p.strength_neg_nm[0]:g} N·m "
            "(flexion / extension)",
            f"active range {self.active_range_deg:g} ± {self.active_range_sd_deg:g}°",
        ]
        if self.initial_effort != 1.0:
            parts.append(f"first-attempt effort {self.initial_effort:.0%}")
        for name, (label, unit, scale) in _PARAM_TEXT.items():
            value = float(getattr(p, name)[0])
            if not math.isclose(value, _BASE_ELBOW_RAD[name], rel_tol=1e-12, abs_tol=1e-12):
                parts.append(f"{label} {value * scale:g}{unit}")
        for name, (label, unit) in _ARM_TEXT.items():
            if getattr(arm, name) != getattr(base_arm, name):
                parts.append(f"{label} {getattr(arm, name):g}{unit}")
        return "; ".join(parts)


_DEG = 180.0 / math.pi
#: How :meth:`DelgadoSubject.numbers` names the joint-model fields a subject sets apart from the
#: common elbow: field -> (label, unit, scale from the stored SI value).
_PARAM_TEXT: dict[str, tuple[str, str, float]] = {
    "rom_min_rad": ("comfortable range from", "°", _DEG),
    "rom_max_rad": ("comfortable range up to", "°", _DEG),
    "end_stiffness_nm_rad": ("end-range stiffness", " N·m/rad", 1.0),
    "damping_nms": ("viscous damping", " N·m·s/rad", 1.0),
    "spasticity_pos_nms": ("spasticity of the extensors", " N·m·s/rad", 1.0),
    "spasticity_neg_nms": ("spasticity of the flexors", " N·m·s/rad", 1.0),
    "spasticity_threshold_rad_s": ("spasticity above", "°/s", _DEG),
    "fatigue_max": ("fatigue at most", "", 1.0),
    "fatigue_load_s": ("fatigue load constant", " s", 1.0),
    "effort_forgetting": ("effort kept per attempt f_s", "", 1.0),
}
_ARM_TEXT: dict[str, tuple[str, str]] = {
    "contact_noise_n": ("shifting on the pad", " N"),
    "guard_nm": ("guarding", " N·m"),
    "guard_tau_s": ("guarding fades in", " s"),
    "emg_gain_mv": ("sEMG at full activation", " mV"),
}

#: The common elbow (chosen, see the module notes); subjects differ from it where noted.
_BASE_ELBOW: dict[str, float] = dict(
    inertia_kgm2=0.079 + 0.02,  # forearm + hand (Winter) + the exoskeleton's forearm link
    damping_nms=0.2,
    stiffness_nm_rad=1.0,
    rest_angle_deg=30.0,
    gravity_nm=2.85,
    hang_angle_deg=-90.0,
    rom_min_deg=-10.0,
    rom_max_deg=130.0,
    end_stiffness_nm_rad=10.0,
    reaction_time_s=0.4,
    submovement_time_s=1.5,
    submovement_gain=0.9,
    submovement_launch=1.0,
    target_tolerance_deg=2.0,
    spasticity_pos_nms=0.0,
    spasticity_neg_nms=0.0,
    spasticity_threshold_deg_s=60.0,
    effort_forgetting=0.6,
    effort_error_ref=0.05,
    effort_min=0.05,
    fatigue_max=0.3,
    fatigue_load_s=600.0,
    motor_noise_nm=0.02,
    motor_noise_fraction=0.02,
    sensor_angle_noise_deg=0.0,
)
_BASE_ELBOW_RAD = {
    (k[: -len("_deg")] + "_rad" if k.endswith("_deg") else k.replace("_deg_s", "_rad_s")): (
        math.radians(v) if "deg" in k else v
    )
    for k, v in _BASE_ELBOW.items()
}
_BASE_ELBOW_RAD["spasticity_threshold_rad_s"] = math.radians(60.0)


def _elbow(strength_flex_nm: float, strength_ext_nm: float, **kw: float) -> JointPatientParams:
    """An elbow in the exoskeleton's posture: the common elbow with ``kw`` changed."""
    base = dict(_BASE_ELBOW, strength_pos_nm=strength_flex_nm, strength_neg_nm=strength_ext_nm)
    base.update(kw)
    return JointPatientParams(**base, dof="elbow")


DELGADO_SUBJECTS: dict[str, DelgadoSubject] = {
    s.name: s
    for s in (
        DelgadoSubject(
            "delgado-s1",
            "SCI, general atrophy: completes early attempts, struggles later (tires fast)",
            _elbow(
                4.0,
                3.0,
                fatigue_max=0.97,
                fatigue_load_s=4.0,
                spasticity_pos_nms=0.7,
                spasticity_neg_nms=0.7,
                spasticity_threshold_deg_s=10.0,
            ),
            active_range_deg=75.0,
            active_range_sd_deg=0.0,
            initial_effort=1.0,
            give_up_s=6.0,
            paper_takeovers="later attempts",
            paper_accuracy_pct=96.85,
            arm=StrappedArm(emg_gain_mv=0.03),
            paper_training_effort_pct=34.0,
        ),
        DelgadoSubject(
            "delgado-s2",
            "SCI, small active range: the exoskeleton finishes most attempts (8 of 10)",
            _elbow(4.0, 3.0, rom_max_deg=50.0, end_stiffness_nm_rad=40.0),
            active_range_deg=48.0,
            active_range_sd_deg=8.0,
            initial_effort=1.0,
            give_up_s=6.0,
            paper_takeovers="8 of 10",
            paper_accuracy_pct=77.91,
        ),
        DelgadoSubject(
            "delgado-s3",
            "incomplete SCI: struggles in the first one or two attempts, then moves alone",
            _elbow(5.0, 4.0, effort_forgetting=0.9),
            active_range_deg=75.0,
            active_range_sd_deg=0.0,
            initial_effort=0.02,
            give_up_s=6.0,
            paper_takeovers="first 2",
            paper_accuracy_pct=94.61,
            arm=StrappedArm(guard_nm=0.9, guard_tau_s=10.0),
        ),
        DelgadoSubject(
            "delgado-s4",
            "Duchenne muscular dystrophy: never leaves the resting region (assisted in all ten)",
            _elbow(0.05, 0.05, rom_min_deg=5.0, end_stiffness_nm_rad=10.0),
            active_range_deg=75.0,
            active_range_sd_deg=0.0,
            initial_effort=1.0,
            give_up_s=6.0,
            paper_takeovers="10 of 10",
            paper_accuracy_pct=93.82,
        ),
        DelgadoSubject(
            "delgado-s5",
            "incomplete SCI: like s3, difficulties at first, then alone",
            _elbow(4.5, 4.0, effort_forgetting=0.8),
            active_range_deg=75.0,
            active_range_sd_deg=0.0,
            initial_effort=0.03,
            give_up_s=6.0,
            paper_takeovers="first 1-2",
            paper_accuracy_pct=92.91,
            arm=StrappedArm(guard_nm=1.5, guard_tau_s=10.0),
        ),
    )
}


def subject_names() -> tuple[str, ...]:
    """The virtual subjects' preset names."""
    return tuple(DELGADO_SUBJECTS)


def get_subject(name: str) -> DelgadoSubject:
    """A virtual subject by name; unknown names are refused with the list."""
    try:
        return DELGADO_SUBJECTS[name]
    except KeyError:
        raise ParameterError(
            f"unknown exoskeleton subject {name!r}; choose one of {', '.join(DELGADO_SUBJECTS)}"
        ) from None
