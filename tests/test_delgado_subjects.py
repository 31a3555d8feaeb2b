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
