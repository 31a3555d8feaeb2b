"""The five Delgado subjects: the module notes state the code's numbers, and the subjects'
resting behaviour (the passive training) differs, by the documented mechanisms."""

from __future__ import annotations

import re

import numpy as np
import pytest

import asneeded.models.delgado_subjects as ds
from asneeded.devices.elbow_exo import StrappedArm


def _block(doc: str, name: str) -> str:
    """The notes' paragraph of one subject, whitespace collapsed."""
    names = list(ds.subject_names())
    start = doc.index(f"\n{name}\n")
    later = [doc.find(f"\n{n}\n", start + 1) for n in names if n != name]
    ends = [e for e in later if e > start] + [doc.find("\n\nThe accuracies", start)]
    return re.sub(r"\s+", " ", doc[start : min(e for e in ends if e > 0)])


@pytest.mark.parametrize("name", ds.subject_names())
def test_the_notes_state_the_numbers_of_the_code(name):
    """Each subject's ``numbers:`` line in the module docstring is what its parameters say (the
    notes once said 90 %/12 s of fatigue for s1 where the code had 0.97/4 s)."""
    sub = ds.get_subject(name)
    block = _block(ds.__doc__, name)
    assert f"numbers: {sub.numbers()}" in block
    assert f"{sub.paper_accuracy_pct:.2f} %" in block  # Table 1


def test_numbers_follow_the_parameters():
    """numbers() is rendered from the fields: a changed field changes the text."""
    import dataclasses

    s1 = ds.get_subject("delgado-s1")
    changed = dataclasses.replace(s1, params=s1.params.replace(fatigue_max=0.9))
    assert "fatigue at most 0.9;" in changed.numbers() and "0.97" not in changed.numbers()
    guarded = dataclasses.replace(s1, arm=StrappedArm(guard_nm=0.4))
    assert "guarding 0.4 N·m" in guarded.numbers()


def test_no_two_subjects_share_a_resting_elbow():
    """The passive training sees the joint's passive mechanics and the strapped arm: no two
    subjects may have the same (the cause of four bit-identical models)."""
    passive = (
        "damping_nms", "stiffness_nm_rad", "rom_min_rad", "rom_max_rad", "end_stiffness_nm_rad",
        "spasticity_pos_nms", "spasticity_neg_nms", "spasticity_threshold_rad_s", "gravity_nm",
    )  # fmt: skip
    seen = {}
    for name, sub in ds.DELGADO_SUBJECTS.items():
        key = (tuple(float(getattr(sub.params, f)[0]) for f in passive), sub.arm)
        assert key not in seen, f"{name} rests like {seen.get(key)}"
        seen[key] = name
    # Table 1's mean is 91.22 %; the text's 91.225 % is the same to its rounding
    mean = np.mean([s.paper_accuracy_pct for s in ds.DELGADO_SUBJECTS.values()])
    assert mean == pytest.approx(91.225, abs=0.006)


def _relaxed_fsr_and_biceps(name: str, seconds: float, speed_deg_s: float = 0.0):
    """A subject in the exoskeleton, relaxed, moved at ``speed_deg_s`` (deg/s, 0: held):
    the FSR (V) and the biceps sEMG RMS (mV) of each 100 Hz period."""
    from asneeded.devices.elbow_exo import ElbowExo
    from asneeded.models.joint_patient import JointPatients

    sub = ds.get_subject(name)
    dev = ElbowExo(JointPatients(sub.params, seed=0), seed=0, start_deg=30.0, arm=sub.arm)
    dev.command(np.array([np.radians(speed_deg_s)]))
    fsr, emg = [], []
    for _ in range(round(seconds * 100)):
        dev.advance()
        s = dev.read()
        fsr.append(s.fsr_v[0])
        emg.append(float(np.sqrt(np.mean(s.emg_mv["biceps"] ** 2))))
    return np.array(fsr), np.array(emg)


def test_guarding_lifts_the_forearm_off_the_pad_and_fades():
    """s5's guarding: early in the session the FSR reads lower than a calm arm's and the biceps
    shows it; after a few time constants both are back."""
    sub = ds.get_subject("delgado-s5")
    fsr, emg = _relaxed_fsr_and_biceps("delgado-s5", 5 * sub.arm.guard_tau_s)
    calm, calm_emg = _relaxed_fsr_and_biceps("delgado-s4", 5 * sub.arm.guard_tau_s)
    early, late = slice(50, 200), slice(-200, None)
    assert np.mean(fsr[early]) < np.mean(calm[early]) - 0.3
    assert np.mean(emg[early]) > 5 * np.mean(emg[late])
    assert np.mean(emg[late]) == pytest.approx(np.mean(calm_emg[late]), rel=0.3)


def test_spasticity_is_a_stretch_reflex_the_biceps_semg_shows():
    """s1, moved passively toward extension faster than its reflex threshold: the stretched
    biceps fires, activation a = k_s (|θ̇| − θ̇_th) / S+ on top of the instrument's floor (the
    same noise draws: the sEMG scales by (floor + gain·a) / floor); held still it does not."""
    from asneeded.devices.elbow_exo import ElbowExoParams

    sub = ds.get_subject("delgado-s1")
    p = sub.params
    a = p.spasticity_neg_nms[0] * (np.radians(20.0) - p.spasticity_threshold_rad_s[0])
    a /= p.strength_pos_nm[0]
    floor = ElbowExoParams().emg_baseline_mv
    _, moving = _relaxed_fsr_and_biceps("delgado-s1", 1.0, speed_deg_s=-20.0)
    _, still = _relaxed_fsr_and_biceps("delgado-s1", 1.0)
    ratio = np.mean(moving[30:]) / np.mean(still[30:])
    assert ratio == pytest.approx((floor + sub.arm.emg_gain_mv * a) / floor, rel=0.02)
    assert ratio > 1.05


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"contact_noise_n": -0.1}, "contact_noise_n must be >= 0"),
        ({"guard_tau_s": 0.0}, "guard_tau_s must be > 0"),
        ({"emg_gain_mv": float("nan")}, "finite"),
        ({"guard_nm": True}, "finite number"),
    ],
)
def test_strapped_arm_is_validated(kw, match):
    from asneeded._validation import ParameterError

    with pytest.raises(ParameterError, match=match):
        StrappedArm(**kw)
