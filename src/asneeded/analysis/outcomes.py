"""Clinical outcome measures per visit, validated to their scales (Frullo et al. sect. 2.5.4, 3.2).

The study measured, at baseline and after treatment (post-treatment, 2 weeks, 2 months), the
Action Research Arm Test (ARAT, primary), the Modified Ashworth Scale (MAS), the Graded Redefined
Assessment of Strength, Sensibility and Prehension (GRASSP: strength, sensation, prehension) and
grip/pinch strength by dynamometer. One :class:`OutcomeRecord` is one visit of one patient (the
treated arm); the store keeps them in the patient's record (attribute ``clinical_outcomes``,
keyed by visit), pseudonymous like everything else. The pre–post change is the follow-up value
minus the baseline value (sect. 2.6.2: "a value greater than zero would signify an increase").

Scales (per arm; the paper cites Lyle 1981, Bohannon & Smith 1987, Kalsi-Ryan et al. 2012):

===========================  ========  ====================================================
measure                      range     notes
===========================  ========  ====================================================
arat                         0–57      19 items scored 0–3
mas                          0, 1, 1+, Modified Ashworth: an ordinal grade, nothing between
                             2, 3, 4   (1+ is kept as 1.5)
grassp_strength              0–50      10 upper-limb muscles, each 0–5
grassp_sensation             0–24      dorsal + palmar, 3 locations each, 0–4
grassp_prehension_ability    0–12      qualitative grasping, 3 grasps, 0–4
grassp_prehension_performance 0–30     quantitative: 6 tasks, 0–5
grip_n                       0–1000 N  hand dynamometer (Jamar: full scale 90 kgf = 883 N)
pinch_n                      0–300 N   pinch gauge (full scale 30 kgf = 294 N)
===========================  ========  ====================================================

The force ranges are the instruments' full scales with a margin: no hand reaches 1000 N of grip
or 300 N of pinch on them, so a larger value is a typing or unit error (kgf, lbf), refused.

Every field is optional (a measure not taken is None); a value outside its scale is refused with
the scale in the message. :func:`record_outcomes` merges a visit per measure: a measure given
replaces only that measure (the change is returned, old -> new), ``clear`` removes one, the other
measures and visits are kept; the whole merge is one atomic edit of the patient's attributes
(:meth:`asneeded.store.Store.edit_attributes`), so concurrent recorders lose nothing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, cast

import pandas as pd

from asneeded._validation import ParameterError

__all__ = [
    "MAS_GRADES",
    "MEASURES",
    "VISITS",
    "OutcomeChange",
    "OutcomeRecord",
    "load_outcomes",
    "outcomes_anova",
    "outcomes_table",
    "prepost_change",
    "record_outcomes",
]

#: The study's visits, in order (baseline, post-treatment, 2 weeks and 2 months after).
VISITS = ("baseline", "post", "2wk", "2mo")

#: measure -> (lowest, highest) of its scale; None: unbounded above.
MEASURES: dict[str, tuple[float, float | None]] = {
    "arat": (0.0, 57.0),
    "mas": (0.0, 4.0),
    "grassp_strength": (0.0, 50.0),
    "grassp_sensation": (0.0, 24.0),
    "grassp_prehension_ability": (0.0, 12.0),
    "grassp_prehension_performance": (0.0, 30.0),
    "grip_n": (0.0, 1000.0),
    "pinch_n": (0.0, 300.0),
}

#: The Modified Ashworth grades (1+ is 1.5).
MAS_GRADES = (0.0, 1.0, 1.5, 2.0, 3.0, 4.0)

_ATTRIBUTE = "clinical_outcomes"

_INTEGER = {
    "arat",
    "grassp_strength",
    "grassp_sensation",
    "grassp_prehension_ability",
    "grassp_prehension_performance",
}


@dataclass(frozen=True)
class OutcomeRecord:
    """One visit's clinical measures of the treated arm (None where not measured)."""

    visit: str
    arat: float | None = None
    mas: float | None = None
    grassp_strength: float | None = None
    grassp_sensation: float | None = None
    grassp_prehension_ability: float | None = None
    grassp_prehension_performance: float | None = None
    grip_n: float | None = None
    pinch_n: float | None = None

    def __post_init__(self) -> None:
        if self.visit not in VISITS:
            raise ParameterError(f"visit must be one of {', '.join(VISITS)}, got {self.visit!r}")
        for f in fields(self):
            if f.name == "visit":
                continue
            v = getattr(self, f.name)
            if v is None:
                continue
            if isinstance(v, str) and f.name == "mas" and v.strip() == "1+":
                object.__setattr__(self, "mas", 1.5)
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ParameterError(f"{f.name} must be a number, got {v!r}")
            lo, hi = MEASURES[f.name]
            unit = " N" if f.name.endswith("_n") else ""
            scale = f"{lo:g} to {hi:g}{unit}" if hi is not None else f">= {lo:g}{unit}"
            if isinstance(v, int) and abs(v) > 2**53:  # beyond any scale (and a float's range)
                raise ParameterError(f"{f.name} is outside its scale ({scale})")
            if not math.isfinite(v) or v < lo or (hi is not None and v > hi):
                raise ParameterError(f"{f.name} = {v!r} is outside its scale ({scale})")
            if f.name in _INTEGER and float(v) != int(v):
                raise ParameterError(f"{f.name} is a whole-number score, got {v!r}")
            if f.name == "mas" and float(v) not in MAS_GRADES:
                raise ParameterError(
                    f"mas = {v!r} is not a Modified Ashworth grade (0, 1, 1+, 2, 3 or 4)"
                )
            object.__setattr__(self, f.name, float(v))

    def measures(self) -> dict[str, float]:
        """The measures taken at this visit."""
        return {k: v for k, v in asdict(self).items() if k != "visit" and v is not None}


@dataclass(frozen=True)
class OutcomeChange:
    """What recording did to one measure of one visit: ``old`` -> ``new`` (None: absent)."""

    measure: str
    old: float | None
    new: float | None

    def __str__(self) -> str:
        if self.old is None:
            return f"{self.measure} {format_measure(self.measure, self.new)} (new)"
        if self.new is None:
            return f"{self.measure} {format_measure(self.measure, self.old)} removed"
        if self.old == self.new:
            return f"{self.measure} {format_measure(self.measure, self.new)} (unchanged)"
        old, new = format_measure(self.measure, self.old), format_measure(self.measure, self.new)
        return f"{self.measure} {old} -> {new} (corrected)"


def format_measure(measure: str, value: float | None) -> str:
    """A measure's value as a clinician writes it (MAS 1.5 is "1+")."""
    if value is None:
        return "-"
    if measure == "mas" and value == 1.5:
        return "1+"
    return f"{value:g}"


def record_outcomes(
    store: Any, patient_code: str, record: OutcomeRecord, clear: Iterable[str] = ()
) -> list[OutcomeChange]:
    """Merge one visit's measures into the patient's record, per measure; return the changes.

    Each measure of ``record`` replaces that measure of the visit (other measures and visits are
    kept); each measure named in ``clear`` is removed from the visit (a visit left with no
    measure is removed). Refused with ParameterError: a record with no measure and nothing to
    clear, an unknown measure in ``clear``, a measure both given and cleared. The read-modify-
    write is one atomic :meth:`~asneeded.store.Store.edit_attributes`.
    """
    if not isinstance(record, OutcomeRecord):
        raise ParameterError("record must be an OutcomeRecord")
    given = record.measures()
    cleared = list(dict.fromkeys(clear))
    unknown = [m for m in cleared if m not in MEASURES]
    if unknown:
        raise ParameterError(
            f"cannot clear {', '.join(map(repr, unknown))}: the measures are {', '.join(MEASURES)}"
        )
    both = [m for m in cleared if m in given]
    if both:
        raise ParameterError(f"{', '.join(both)} given and cleared at once: give one or the other")
    if not given and not cleared:
        raise ParameterError(
            f"no measure given for visit {record.visit}: give at least one (e.g. arat), or "
            "clear one; nothing was recorded"
        )

    def merge(attributes: dict[str, Any]) -> list[OutcomeChange]:
        visits = attributes.setdefault(_ATTRIBUTE, {})
        if not isinstance(visits, dict):
            raise ParameterError(f"patient {patient_code}'s stored outcomes are not a visit table")
        visit = dict(visits.get(record.visit) or {})
        changes = [OutcomeChange(m, visit.get(m), v) for m, v in given.items()]
        visit.update(given)
        changes += [OutcomeChange(m, visit.pop(m, None), None) for m in cleared]
        if visit:
            visits[record.visit] = visit
        else:
            visits.pop(record.visit, None)
        return changes

    return cast(list[OutcomeChange], store.edit_attributes(patient_code, merge))


def load_outcomes(store: Any, patient_code: str) -> list[OutcomeRecord]:
    """The patient's stored visits, in visit order (ParameterError naming the visit for a stored
    value outside its scale, e.g. one recorded before the scales were enforced)."""
    stored = (store.get_patient(patient_code).attributes or {}).get(_ATTRIBUTE, {})
    out = []
    for v in VISITS:
        if v not in stored:
            continue
        try:
            out.append(OutcomeRecord(visit=v, **stored[v]))
        except (ParameterError, TypeError) as exc:
            raise ParameterError(
                f"patient {patient_code}, visit {v}: stored outcomes are invalid ({exc}); "
                "correct the measure with `asneeded outcomes record` or remove it with --clear"
            ) from None
    return out


def outcomes_table(
    records: Mapping[str, Iterable[OutcomeRecord]], groups: Mapping[str, str] | None = None
) -> pd.DataFrame:
    """Long table (patient, group, visit, measure, value) from {patient: records}."""
    rows = []
    for code, recs in records.items():
        for r in recs:
            for m, v in r.measures().items():
                rows.append(
                    {
                        "patient": code,
                        "group": (groups or {}).get(code),
                        "visit": r.visit,
                        "measure": m,
                        "value": v,
                    }
                )
    return pd.DataFrame(rows, columns=["patient", "group", "visit", "measure", "value"])


def prepost_change(table: pd.DataFrame) -> pd.DataFrame:
    """Each follow-up value minus the patient's baseline value, per measure (sect. 2.6.2).

    Input: the long table of :func:`outcomes_table`. Output: one row per patient, measure and
    follow-up visit with ``change`` (NaN where the baseline or the follow-up is missing).
    """
    need = {"patient", "visit", "measure", "value"}
    if not need <= set(table.columns):
        raise ParameterError(f"the table needs the columns {sorted(need)}")
    bad = set(table["visit"]) - set(VISITS)
    if bad:
        raise ParameterError(f"unknown visits {sorted(bad)}; the visits are {', '.join(VISITS)}")
    grouped = "group" in table.columns and bool(table["group"].notna().any())
    keys = ["patient", "measure"] + (["group"] if grouped else [])
    wide = table.pivot_table(index=keys, columns="visit", values="value", aggfunc="first")
    wide = wide.reindex(columns=list(VISITS))
    out = []
    for visit in VISITS[1:]:
        part = wide.reset_index()[keys].copy()
        part["visit"] = visit
        part["change"] = (wide[visit] - wide["baseline"]).to_numpy()
        out.append(part)
    result = pd.concat(out, ignore_index=True)
    result["visit"] = pd.Categorical(result["visit"], categories=list(VISITS[1:]), ordered=True)
    return result.sort_values([*keys, "visit"]).reset_index(drop=True)


def outcomes_anova(table: pd.DataFrame, rule: str = "exclude-3-replace-mean") -> pd.DataFrame:
    """Mixed ANOVA of each clinical measure over the visits, between groups (Table 3).

    Input: the long table of :func:`outcomes_table` with its ``group`` column. Per measure, the
    pre-post changes of the follow-ups (:func:`prepost_change`) are completed by the clinical
    missing-data rule (sect. 2.5: one follow-up missing is replaced by the patient's mean
    change, two or more exclude the patient, as does a missing baseline; ``rule="listwise"``
    excludes any gap), the baseline enters as a change of 0, and
    :func:`asneeded.analysis.mixed_anova` tests group x visit on the four visits: the paper's
    df (3, 33) for 13 patients in two groups. Visit and group x visit are the same as on the raw
    values (a per-patient shift leaves within-subject effects unchanged); the group row tests
    the mean change. Measures without enough patients for an error term are left out.
    Returns the ANOVA rows with ``measure`` and ``excluded_patients`` columns in front.
    """
    from asneeded.analysis.anova import missing_data, mixed_anova

    if "group" not in table.columns or table["group"].isna().any():
        raise ParameterError("every patient needs a group for the clinical-outcomes ANOVA")
    change = prepost_change(table)
    follow_ups = list(VISITS[1:])
    rows = []
    for measure, part in change.groupby("measure", sort=True):
        part = part.assign(visit=part["visit"].astype(str))
        done, excluded = missing_data(
            part, "change", "visit", "patient", rule=rule, max_missing=2, levels=follow_ups
        )
        if done.empty:
            continue
        base = done.drop_duplicates("patient").assign(visit=VISITS[0], change=0.0)
        full = pd.concat([base, done], ignore_index=True)
        try:
            res = mixed_anova(full, "change", "visit", "group", "patient")
        except ParameterError:
            continue  # one group left, or no error degrees of freedom
        res.insert(0, "excluded_patients", len(excluded))
        res.insert(0, "measure", measure)
        rows.append(res)
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
