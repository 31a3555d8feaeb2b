"""Clinical outcome records: scales, storage per patient, pre-post change."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from asneeded._validation import ParameterError
from asneeded.analysis import mixed_anova
from asneeded.analysis.outcomes import (
    MEASURES,
    VISITS,
    OutcomeRecord,
    load_outcomes,
    outcomes_anova,
    outcomes_table,
    prepost_change,
    record_outcomes,
)
from asneeded.store import Store


def test_scales_are_enforced_with_the_scale_in_the_message():
    OutcomeRecord("baseline", arat=57, mas=4, grassp_strength=50, grip_n=120.5)
    assert OutcomeRecord("post", mas="1+").mas == 1.5
    for field, bad in [
        ("arat", 58),
        ("arat", -1),
        ("arat", 12.5),  # whole-number score
        ("mas", 4.5),
        ("grassp_sensation", 25),
        ("grassp_prehension_ability", 13),
        ("grassp_prehension_performance", 31),
        ("grip_n", -3.0),
        ("pinch_n", math.nan),
    ]:
        with pytest.raises(ParameterError, match=field):
            OutcomeRecord("baseline", **{field: bad})
    with pytest.raises(ParameterError, match="visit must be one of"):
        OutcomeRecord("week-3", arat=10)
    with pytest.raises(ParameterError, match="number"):
        OutcomeRecord("baseline", arat=True)
    assert set(MEASURES) == {f for f in OutcomeRecord.__dataclass_fields__ if f != "visit"}


def test_records_are_stored_per_patient_and_change_is_followup_minus_baseline(tmp_path):
    with Store(tmp_path / "clinic.db") as db:
        a, b = db.new_patient(), db.new_patient()
        record_outcomes(db, a, OutcomeRecord("baseline", arat=25, mas=1.5, grip_n=40.0))
        record_outcomes(db, a, OutcomeRecord("post", arat=27, mas=1.0, grip_n=55.0))
        record_outcomes(db, a, OutcomeRecord("2mo", arat=30, grip_n=52.0))
        record_outcomes(db, a, OutcomeRecord("post", arat=28, mas=1.0, grip_n=55.0))  # corrected
        record_outcomes(db, b, OutcomeRecord("baseline", arat=10))
        record_outcomes(db, b, OutcomeRecord("2wk", arat=9))
        recs = {code: load_outcomes(db, code) for code in (a, b)}
    assert [r.visit for r in recs[a]] == ["baseline", "post", "2mo"]
    assert recs[a][1].arat == 28.0
    table = outcomes_table(recs, groups={a: "AAN", b: "ST"})
    change = prepost_change(table)
    row = lambda p, m, v: change[  # noqa: E731
        (change.patient == p) & (change.measure == m) & (change.visit == v)
    ]["change"].item()
    assert row(a, "arat", "post") == 3.0
    assert row(a, "arat", "2mo") == 5.0
    assert math.isnan(row(a, "arat", "2wk"))  # missed visit
    assert row(a, "mas", "post") == -0.5  # a decrease is negative
    assert row(a, "grip_n", "2mo") == 12.0
    assert row(b, "arat", "2wk") == -1.0
    assert set(change["group"]) == {"AAN", "ST"}
    # one row per patient, measure and follow-up visit
    assert len(change) == 3 * table.groupby(["patient", "measure"]).ngroups


def test_prepost_change_refuses_unknown_visits():
    table = outcomes_table({"sub-0001": [OutcomeRecord("baseline", arat=3)]})
    table.loc[0, "visit"] = "week-9"
    with pytest.raises(ParameterError, match="unknown visits"):
        prepost_change(table)
    with pytest.raises(ParameterError, match="columns"):
        prepost_change(table.drop(columns=["value"]))


def test_change_without_groups_and_through_the_cli(tmp_path):
    import json
    import os

    from clitools import run_cli

    table = outcomes_table(
        {"sub-0001": [OutcomeRecord("baseline", arat=3), OutcomeRecord("post", arat=5)]}
    )
    change = prepost_change(table)  # no group given: the rows are still there
    assert change[change.visit == "post"]["change"].item() == 2.0
    env = os.environ | {"ASNEEDED_STORE": str(tmp_path / "c.db")}
    with Store(tmp_path / "c.db") as db:
        code = db.new_patient()
    for args in (["--visit", "baseline", "--arat", "25", "--mas", "1+"],
                 ["--visit", "2mo", "--arat", "30", "--mas", "1"]):  # fmt: skip
        assert run_cli("outcomes", "record", code, *args, env=env).returncode == 0
    shown = json.loads(run_cli("outcomes", "show", code, "--json", env=env).stdout)
    delta = {(c["measure"], c["visit"]): c["change"] for c in shown["change"]}
    assert delta[("arat", "2mo")] == 5.0 and delta[("mas", "2mo")] == -0.5
    bad = run_cli("outcomes", "record", code, "--visit", "post", "--arat", "60", env=env)
    assert bad.returncode == 2 and "0 to 57" in bad.stderr


def _clinical_table(seed: int = 1, n_aan: int = 6, n_st: int = 7):
    """ARAT and MAS at the four visits for two groups, the AAN group gaining faster."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_aan + n_st):
        group = "aan" if i < n_aan else "st"
        arat0, mas0 = rng.uniform(10, 40), rng.uniform(0.5, 2.5)
        for k, visit in enumerate(VISITS):
            gain = (2.0 if group == "aan" else 1.0) * k
            for measure, value in (("arat", arat0 + gain + rng.normal(0, 2)), ("mas", mas0)):
                rows.append(
                    {"patient": f"p{i}", "group": group, "visit": visit, "measure": measure,
                     "value": value}
                )  # fmt: skip
    return pd.DataFrame(rows)


def test_outcomes_anova_has_the_papers_design_and_equals_the_anova_of_the_values():
    table = _clinical_table()
    out = outcomes_anova(table)
    arat = out[out.measure == "arat"].set_index("effect")
    # Table 3: 6 AAN and 7 ST patients, four visits -> df (3, 33)
    assert (arat.loc["visit", "df1"], arat.loc["visit", "df2"]) == (3, 33)
    assert (arat.loc["group:visit", "df1"], arat.loc["group:visit", "df2"]) == (3, 33)
    raw = mixed_anova(table[table.measure == "arat"], "value", "visit", "group", "patient")
    raw = raw.set_index("effect")
    for effect in ("visit", "group:visit"):
        for col in ("F", "p", "eps_gg", "p_gg"):
            assert arat.loc[effect, col] == pytest.approx(raw.loc[effect, col], rel=1e-9)
    assert arat.loc["visit", "p"] < 1e-3 and arat.loc["group:visit", "p"] < 0.05
    # MAS constant over the visits: no change at all, no F to speak of
    assert not np.isfinite(out[(out.measure == "mas") & (out.effect == "visit")]["F"]).any()


def test_outcomes_anova_missing_follow_ups_follow_the_clinical_rule():
    table = _clinical_table()
    drop_one = (table.patient == "p0") & (table.visit == "2wk")
    drop_two = (table.patient == "p1") & table.visit.isin(["post", "2mo"])
    drop_base = (table.patient == "p7") & (table.visit == "baseline")
    out = outcomes_anova(table[~(drop_one | drop_two | drop_base)])
    arat = out[out.measure == "arat"].set_index("effect")
    # p1 (two follow-ups) and p7 (no baseline) are out, p0 keeps its mean change: 11 patients
    assert arat.loc["visit", "excluded_patients"] == 2
    assert arat.loc["visit", "df2"] == 3 * (11 - 2)
    listwise = outcomes_anova(table[~drop_one], rule="listwise")
    assert listwise.set_index("effect").loc["visit", "df2"].tolist()[0] == 3 * (12 - 2)


def test_outcomes_anova_needs_groups():
    with pytest.raises(ParameterError, match="group"):
        outcomes_anova(_clinical_table().assign(group=None))


def test_mas_takes_its_grades_only_and_forces_have_their_instruments_ranges():
    for grade in (0, 1, "1+", 2, 3, 4):
        OutcomeRecord("baseline", mas=grade)
    for bad in (0.3, 1.2, 2.7, 3.5):
        with pytest.raises(ParameterError, match="not a Modified Ashworth grade"):
            OutcomeRecord("baseline", mas=bad)
    OutcomeRecord("baseline", grip_n=1000.0, pinch_n=300.0)
    with pytest.raises(
        ParameterError, match=r"grip_n = 1000.5 is outside its scale \(0 to 1000 N\)"
    ):
        OutcomeRecord("baseline", grip_n=1000.5)
    with pytest.raises(ParameterError, match=r"pinch_n .* \(0 to 300 N\)"):
        OutcomeRecord("baseline", pinch_n=1e9)


def test_record_outcomes_merges_per_measure_and_returns_each_change(tmp_path):
    with Store(tmp_path / "m.db") as db:
        code = db.new_patient(attributes={"virtual_patient": {"k": 1}})
        first = record_outcomes(db, code, OutcomeRecord("baseline", arat=25, mas="1+"))
        assert [str(c) for c in first] == ["arat 25 (new)", "mas 1+ (new)"]
        record_outcomes(db, code, OutcomeRecord("post", arat=30))
        fixed = record_outcomes(db, code, OutcomeRecord("baseline", arat=26, grip_n=40.0))
        assert [str(c) for c in fixed] == ["arat 25 -> 26 (corrected)", "grip_n 40 (new)"]
        gone = record_outcomes(db, code, OutcomeRecord("post"), clear=["arat"])
        assert [str(c) for c in gone] == ["arat 30 removed"]
        assert [r.visit for r in load_outcomes(db, code)] == ["baseline"]  # emptied: removed
        assert load_outcomes(db, code)[0].measures() == {"arat": 26.0, "mas": 1.5, "grip_n": 40.0}
        assert db.get_patient(code).attributes["virtual_patient"] == {"k": 1}  # kept
        with pytest.raises(ParameterError, match="no measure given for visit 2wk"):
            record_outcomes(db, code, OutcomeRecord("2wk"))
        with pytest.raises(ParameterError, match="given and cleared at once"):
            record_outcomes(db, code, OutcomeRecord("2wk", arat=3), clear=["arat"])
        with pytest.raises(ParameterError, match="cannot clear 'speed'"):
            record_outcomes(db, code, OutcomeRecord("2wk"), clear=["speed"])
        # a value stored before the scales were enforced: a clear error naming the visit
        db.update_attributes(code, {"clinical_outcomes": {"post": {"mas": 2.7}}})
        with pytest.raises(ParameterError, match="visit post: stored outcomes are invalid"):
            load_outcomes(db, code)
