"""The errors a user can reach through the CLI (issue 11, items 9, 10 and the CLI parts of 11).

Each test names the defect it pins. They go through the CLI's entry point in-process
(``cli_inprocess.run``, fast) and, for a few, the installed console script (``clitools.run_cli``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from cli_inprocess import check_clean_end, run
from clitools import run_cli

SEED_MAX = 2**32 - 1
ID_OVERFLOW = str(2**63)  # 9223372036854775808: one past SQLite's largest integer


def _one_error_line(ran, code: int = 2) -> str:
    assert ran.code == code, ran
    assert not check_clean_end(ran), ran
    lines = ran.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), ran
    return lines[0]


@pytest.fixture
def participants(tmp_path: Path):
    def write(text: str) -> str:
        path = tmp_path / "participants.csv"
        path.write_text(text)
        return str(path)

    return write


def _assign(csv: str, *extra: str):
    return run(["study", "assign", csv, "--factors", "age", "--bins", "age=45", *extra])


# ----------------------------------------------------- item 9: no identifier through a CSV
@pytest.mark.parametrize(
    "columns",
    [
        ("email", "dob"),
        ("E-mail",),
        ("Date of Birth",),
        ("date_of_birth",),
        ("phone",),
        ("Address",),
        ("patient_name",),
        ("MRN",),
        ("ssn",),
    ],
)
def test_assign_refuses_identifier_columns(participants, columns) -> None:
    header = ",".join(("code", "age", *columns))
    rows = [
        ",".join(("sub-0001", "40", *("jane.doe@example.org" for _ in columns))),
        ",".join(("sub-0002", "50", *("1980-01-01" for _ in columns))),
    ]
    line = _one_error_line(_assign(participants("\n".join([header, *rows]) + "\n"), "--json"))
    assert all(c in line for c in columns)
    assert "jane.doe" not in line and "1980" not in line


@pytest.mark.parametrize(
    "code", ["Jane Doe", "jane.doe@example.org", "J.D.", "0001", "sub-", "sub-00 01", ""]
)
def test_assign_refuses_codes_that_are_not_pseudonymous(participants, code) -> None:
    csv = participants(f"code,age\nsub-0001,40\n{code},50\nsub-0003,60\n")
    ran = _assign(csv, "--json")
    line = _one_error_line(ran)
    assert "'code'" in line and "row 2" in line and "line 3" in line
    if code in ("Jane Doe", "jane.doe@example.org", "J.D.", "sub-00 01"):
        assert code not in line and code not in ran.out  # it may be personal data


def test_assign_refuses_repeated_codes(participants) -> None:
    rows = "".join(f"sub-{i},{40 + i}\n" for i in (1, 1, 2, 3, 4, 5))  # 6 rows, 5 codes
    ran = _assign(participants("code,age\n" + rows), "--json")
    line = _one_error_line(ran)
    assert "row 2" in line and "row 1" in line and ran.out == ""


def test_assign_codes_and_groups_in_the_json(participants) -> None:
    rows = "".join(f"sub-{i:04d},{35 + 3 * i}\n" for i in range(1, 7))
    ran = _assign(participants("code,age\n" + rows), "--json")
    assert ran.code == 0 and not check_clean_end(ran), ran
    out = json.loads(ran.out)
    assert list(out["assignment"]) == [f"sub-{i:04d}" for i in range(1, 7)]


# --------------------------------------------- item 11: small study, empty group, markup
def test_assign_three_participants_seed_0_uses_both_groups(participants) -> None:
    # three participants of distinct levels meet a tie each time; ties used to be random, so
    # seed 0 put all three in ST and the balance check failed with '<not ST>'
    csv = participants("code,age,arat\nsub-1,30,10\nsub-2,50,40\nsub-3,60,30\n")
    for seed in range(5):
        ran = run(
            [
                *("study", "assign", csv, "--factors", "age,arat", "--bins", "age=40,55"),
                *("--bins", "arat=20,35", "--seed", str(seed), "--json"),
            ]
        )
        assert ran.code == 0 and not check_clean_end(ran), ran
        out = json.loads(ran.out)
        assert set(out["assignment"].values()) == {"AAN", "ST"}
        assert 0 <= out["better_than_pct"] <= 100


def test_assign_with_an_empty_group_keeps_the_assignment(participants) -> None:
    csv = participants("code,age\nsub-1,30\nsub-2,50\nsub-3,60\n")
    ran = _assign(csv, "--fixed-start", "ST,ST,ST", "--json")
    assert ran.code == 0 and not check_clean_end(ran), ran
    out = json.loads(ran.out)
    assert set(out["assignment"].values()) == {"ST"}
    assert out["better_than_pct"] is None and "AAN is empty" in out["balance_note"]
    three = _assign(csv, "--groups", "A,B,C")
    assert three.code == 0 and "not defined" in three.out, three
    assert "<not" not in three.out + three.err


def test_bins_message_is_printed_whole(participants) -> None:
    # rich read '[nan]' as markup: the message stopped at "got"
    csv = participants("code,age\nsub-1,30\nsub-2,50\n")
    line = _one_error_line(run(["study", "assign", csv, "--factors", "age", "--bins", "age=nan"]))
    assert line.endswith("got [nan]")


# ------------------------------------------------------------ item 10: output paths
def _simulate(*extra: str) -> list[str]:
    return ["emken", "simulate", "-s", "fig2", "--steps", "60", *extra]


@pytest.mark.parametrize("what", ["existing-folder", "read-only", "missing-under-a-file"])
def test_simulate_csv_that_cannot_be_written(tmp_path, readonly, what) -> None:
    target = {
        "existing-folder": tmp_path,
        "read-only": readonly / "x.csv",
        "missing-under-a-file": tmp_path / "a-file" / "x.csv",
    }[what]
    (tmp_path / "a-file").write_text("")
    line = _one_error_line(run(_simulate("--csv", str(target))))
    assert "--csv" in line


@pytest.mark.parametrize("name", ["out/a.txt", "a", "fig.PNGX"])
def test_simulate_plot_with_a_suffix_matplotlib_cannot_write(tmp_path, name) -> None:
    csv = tmp_path / "first.csv"
    line = _one_error_line(run(_simulate("--csv", str(csv), "--plot", str(tmp_path / name))))
    assert "--plot" in line and ".png" in line
    assert not csv.exists()  # checked before any work: nothing was written


def test_simulate_plot_in_a_read_only_folder(readonly) -> None:
    line = _one_error_line(run(_simulate("--plot", str(readonly / "fig.png"))))
    assert "--plot" in line


def test_simulate_plot_formats(tmp_path) -> None:
    for name in ("fig.png", "fig.pdf", "fig.svg", "deeper/fig.jpg"):
        ran = run(_simulate("--plot", str(tmp_path / name)))
        assert ran.code == 0 and not check_clean_end(ran), ran
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.parametrize("command", [["emken", "experiment"], ["emken", "demo"]])
@pytest.mark.parametrize("what", ["existing-file", "read-only"])
def test_out_folder_that_cannot_be_written(tmp_path, readonly, command, what) -> None:
    target = tmp_path / "a-file" if what == "existing-file" else readonly / "out"
    (tmp_path / "a-file").write_text("")
    line = _one_error_line(run([*command, "--out", str(target)]))
    assert "--out" in line


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("store") / "s.db"
    ran = run(
        [
            *("session", "run", "--patient-preset", "isci-moderate", "--minutes", "0.5"),
            *("--no-ticks", "--store", str(path)),
        ],
        timeout_s=120,
    )
    assert ran.code == 0, ran
    return str(path)


@pytest.mark.parametrize(
    "command", [["report", "session", "1"], ["report", "patient", "sub-0001"], ["report", "study"]]
)
@pytest.mark.parametrize("what", ["existing-file", "read-only"])
def test_report_out_that_cannot_be_written(tmp_path, readonly, store, command, what) -> None:
    target = tmp_path / "a-file" if what == "existing-file" else readonly / "report"
    (tmp_path / "a-file").write_text("")
    line = _one_error_line(run([*command, "--out", str(target), "--store", store]))
    assert "--out" in line


def test_report_session_id_beyond_sqlite(store) -> None:
    line = _one_error_line(run(["report", "session", ID_OVERFLOW, "--store", store]))
    assert "session_id" in line or "SESSION_ID" in line


@pytest.mark.parametrize(
    "argv",
    [
        ["emken", "experiment", "--seed", "-1"],
        ["emken", "experiment", "--seed", str(SEED_MAX + 1)],
        ["study", "assign", "P", "--factors", "age", "--bins", "age=45", "--seed", "-1"],
        ["study", "assign", "P", "--factors", "age", "--seed", str(SEED_MAX + 1)],
        ["emulate", "--seed", "-1", "--duration-s", "0", "--no-stdin"],
    ],
)
def test_seed_out_of_range(tmp_path, participants, argv) -> None:
    csv = participants("code,age\nsub-1,30\nsub-2,50\n")
    argv = [csv if a == "P" else a for a in argv]
    if "experiment" in argv:
        argv += ["--out", str(tmp_path / "exp")]
    line = _one_error_line(run(argv))
    assert "--seed" in line
    assert not (tmp_path / "exp").exists()


def test_emulate_patient_state_in_a_missing_folder_is_refused_at_the_start(tmp_path) -> None:
    # it used to run, then fail at exit with a traceback (the state is written when it stops)
    proc = run_cli(
        "emulate",
        "--patient-state",
        str(tmp_path / "nonexistent" / "s.json"),
        "--duration-s",
        "0.2",
        "--no-stdin",
        env=dict(os.environ),
    )
    assert proc.returncode == 2, proc.stderr
    assert "port:" not in proc.stdout  # refused before the pseudo-terminal opened
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--patient-state" in lines[0] and "Traceback" not in proc.stderr


# -------------------------------------------------------------- item 11: identify, warnings
@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("exp")
    ran = run(["emken", "experiment", "--out", str(out)])
    assert ran.code == 0, ran
    return str(out / "baseline.csv")


def test_identify_refuses_gains_that_break_observation_1(baseline) -> None:
    # lambda_R K^2 below double precision next to 1: f_R = f_H, which simulate refuses
    line = _one_error_line(run(["emken", "identify", baseline, "--lambda-r", "1e-320"]))
    assert "Observation 1" in line and "out-forget" in line
    forced = run(["emken", "identify", baseline, "--lambda-r", "1e-320", "--allow-unstable"])
    assert forced.code == 0 and "not assist-as-needed" in forced.out, forced


@pytest.mark.parametrize(
    "extra",
    [
        ("--k", "1e-320"),
        ("--k", "1e308"),
        ("--lambda-r", "1e308"),
        ("--g-h", "1e308"),
        ("--impairment", "1e308"),
        ("--steps", "4294967296"),
    ],
)
def test_extreme_numbers_end_cleanly_without_runtime_warnings(extra) -> None:
    ran = run(
        _simulate(*extra) if extra[0] != "--steps" else ["emken", "simulate", "-s", "fig2", *extra]
    )
    assert not check_clean_end(ran), ran  # K = 1e-320 was a LinAlgError after overflow warnings


# ---------------------------------------------------------- the last-resort handler (main)
def test_an_unexpected_error_is_one_line_with_exit_1(monkeypatch) -> None:
    import asneeded.apps.cli.emken as emken_cli

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom in the kernel")

    monkeypatch.setattr(emken_cli, "run_scenario", boom)
    monkeypatch.setenv("ASNEEDED_DEBUG", "0")
    import contextlib
    import io

    from asneeded.apps.cli.main import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["emken", "simulate", "-s", "fig2"])
    assert code == 1
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: asneeded emken simulate failed: RuntimeError: boom")
    assert "ASNEEDED_DEBUG=1" in lines[0]

    debug = run(["emken", "simulate", "-s", "fig2"])  # run() sets ASNEEDED_DEBUG=1
    assert debug.code == 1 and "Traceback" in debug.err
    assert debug.err.strip().splitlines()[-1].startswith("error: asneeded emken simulate failed")


def test_an_os_error_names_the_path_and_the_reason(monkeypatch) -> None:
    import asneeded.apps.cli.emken as emken_cli

    def denied(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", "/data/fig2.csv")

    monkeypatch.setattr(emken_cli, "run_scenario", denied)
    ran = run(["emken", "simulate", "-s", "fig2"])
    assert ran.code == 1
    last = ran.err.strip().splitlines()[-1]
    assert last == (
        "error: asneeded emken simulate failed: PermissionError: /data/fig2.csv: Permission denied"
    )


def test_ctrl_c_exits_130_with_a_message(monkeypatch) -> None:
    import asneeded.apps.cli.emken as emken_cli

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(emken_cli, "run_scenario", interrupted)
    ran = run(["emken", "simulate", "-s", "fig2"])
    line = _one_error_line(ran, code=130)
    assert "interrupted" in line and "emken simulate" in line


def test_usage_errors_are_one_line() -> None:
    for argv in (["emken", "simulate", "--bogus"], ["emken", "simulate"], ["session", "show", "x"]):
        line = _one_error_line(run(argv))
        assert "--help" in line


# -------------------------------------------------------- the real console script, a few
def test_console_script_errors_are_one_line(tmp_path) -> None:
    env = dict(os.environ) | {"ASNEEDED_STORE": str(tmp_path / "s.db"), "NO_COLOR": "1"}
    csv = tmp_path / "p.csv"
    csv.write_text("code,email,age\nsub-1,jane@example.org,40\nsub-2,joe@example.org,50\n")
    (tmp_path / "a-file").write_text("")
    cases = [
        (["study", "assign", str(csv), "--factors", "age"], "email"),
        (["emken", "simulate", "-s", "fig2", "--plot", str(tmp_path / "out" / "a.txt")], "--plot"),
        (["report", "session", ID_OVERFLOW], "session_id"),
        (["emken", "experiment", "--seed", "-1"], "--seed"),
        (["emken", "experiment", "--out", str(tmp_path / "a-file")], "--out"),
    ]
    for argv, fragment in cases:
        proc = run_cli(*argv, env=env, cwd=tmp_path)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, (argv, proc.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), (argv, proc.stderr)
        assert fragment.lower() in lines[0].lower(), (argv, proc.stderr)
        assert "jane@" not in proc.stderr + proc.stdout
    assert not (tmp_path / "out").exists() and not (tmp_path / "emken-experiment").exists()


def test_a_stiffness_that_overflows_the_error_is_refused_at_the_boundary() -> None:
    """k = 1e-320 passed the learner's check (k > 0) and the no-robot scenarios printed
    RuntimeWarnings (g_H/k overflowed): the learner now refuses it with its reason."""
    from asneeded._validation import ParameterError
    from asneeded.models import TrialLearnerParams

    with pytest.raises(ParameterError, match="g_h/k, 1/k and s_max/k are finite"):
        TrialLearnerParams(k=1e-320)
    assert TrialLearnerParams(k=1e-3).n == 1
