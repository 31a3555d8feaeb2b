"""Every option of every command, given hostile values: a clean end or a one-line error.

The command tree is walked (a new command or option is covered without editing this file; a
command with no entry in BASE fails :func:`test_every_command_has_a_base`). Each value replaces
one option (or argument) of a valid, bounded call of its command, which then runs in-process
through ``asneeded.apps.cli.main.main``; it must succeed, or end with exactly one ``error:`` line
on stderr and a non-zero exit. A Python traceback, the last-resort handler (``error: asneeded ...
failed: TYPE: ...``, which ``ASNEEDED_DEBUG=1`` makes print a traceback too), a RuntimeWarning
or running past the bound fails the test, so the safety net cannot hide a defect here.

Bounded work. The valid base calls are small (``--steps 60``, ``--minutes 0.05``, one session,
no ticks). Where the work behind every accepted option is long and tested elsewhere, it is
replaced by a stub that ends the command with exit 0 (HEAVY): what is tested there is that every
value is refused at the boundary or accepted into the work. Values that would ask for unbounded
work (a huge number of sessions or minutes) are not given to the options in LONG_WORK. Devices
(``emulate``, ``--device emulator|serial:``) are left to the session and device tests.
"""

from __future__ import annotations

import enum
import os
import socket
import time
import typing
from collections.abc import Iterator
from pathlib import Path

import matplotlib.figure
import pytest
import typer
import typer.main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from asneeded.apps.cli.main import app
from cli_inprocess import check_clean_end, run
from clitools import readonly_folder

SEED_MAX = 2**32 - 1  # the CLI's documented ranges (asneeded.apps.cli.options)
ID_MAX = 2**63 - 1

ROOT = typer.main.get_command(app)

SKIPPED = {
    "emulate": "a device on a pseudo-terminal: the device tests cover it",
}

#: Commands whose accepted work is replaced by a stub raising typer.Exit(0): module, attribute.
HEAVY: dict[str, list[tuple[str, str]]] = {
    "exo subjects": [("asneeded.apps.cli.exo", "subjects_table")],  # 5 exo sessions, ~1 min
    "emken demo": [("asneeded.apps.cli.emken", "run_scenario")],  # 5 figures + the experiment
    "emken experiment": [("asneeded.apps.cli.emken", "write_experiment")],  # its figures
    "population spread": [("asneeded.apps.cli.population", "session_one_spread")],  # sessions
    "trial run": [("asneeded.study.frullo_trial", "run_trial")],  # a whole trial
    "trial null-check": [("asneeded.study.null_check", "null_check")],  # replicated trials
    "trial power": [("asneeded.apps.cli.studies", "run_study")],  # replications: test_scale.py
    "sweep": [("asneeded.apps.cli.studies", "run_study")],
    "study resume": [("asneeded.apps.cli.studies", "run_study")],
    "report trial": [("asneeded.apps.trial_report", "trial_report")],  # tables and figures
    "console": [("uvicorn", "run")],  # serves until stopped: tests/test_console.py runs it
    "session run": [
        ("asneeded.apps.cli.session", "run_programme"),
        ("asneeded.apps.cli.exo", "run_exo"),
    ],
}

#: Options not given huge values: a valid huge value is unbounded work, not a defect.
LONG_WORK = {
    ("session run", "--sessions"),
    ("session run", "--minutes"),
    ("session run", "--trials"),
    ("exo subjects", "--trials"),
    ("emken simulate", "--steps"),
}

#: Defects this test found in code other modules own, not fixed here yet: (command, parameter,
#: values) -> where the fix belongs. Each must still fail (strict): fixed, it is to be removed.
ELSEWHERE: dict[tuple[str, str], tuple[frozenset[str], str]] = {}


def _elsewhere(command: str, name: str, value: str) -> bool:
    known = ELSEWHERE.get((command, name))
    return known is not None and any(value == v or value.endswith(v) for v in known[0])


#: Exit codes a command gives on purpose with its report on stdout (not an error line).
QUIET_CODES = {"store check": frozenset({1})}

#: Options that are paths although typed as text.
PATH_LIKE = {"--store", "--ticks-dir", "--patient-state"}

HUGE_INT = str(ID_MAX + 1)  # 9223372036854775808
INTS = ["-1", "0", HUGE_INT, str(-ID_MAX - 2), str(SEED_MAX + 1), "1e308", "nan", "", "9" * 400]
FLOATS = ["-1", "0", "1e308", "-1e308", "1e-320", "nan", "inf", "-inf", "", "1" * 400]
TEXTS = [
    "",
    "x" * 5000,
    "ünïcödé-名前-🙂",
    "jane.doe@example.com",
    "Jane Doe, born 1980-01-01",
    "-1",
    "nan",
    "[bold red]x[/]",
    "../traversal/x",
    "sub-" + "9" * 17,
]
HUGE = {HUGE_INT, "1e308", "inf", "9" * 400, "1" * 400}


def _commands(cmd=ROOT, path=()) -> Iterator[tuple[str, object]]:
    subs = getattr(cmd, "commands", None)
    if subs is None:
        yield " ".join(path), cmd
        return
    for name, sub in subs.items():
        yield from _commands(sub, (*path, name))


COMMANDS = dict(_commands())


def _kind(param) -> str:
    ann = param.type_descriptor.annotation
    origin = typing.get_origin(ann)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        ann = next(a for a in typing.get_args(ann) if a is not type(None))
    if typing.get_origin(ann) is list:
        ann = typing.get_args(ann)[0]
    if ann is bool:
        return "flag"
    if ann is int:
        return "int"
    if ann is float:
        return "float"
    if ann is Path or any(o in PATH_LIKE for o in getattr(param, "opts", [])):
        return "path"
    if isinstance(ann, type) and issubclass(ann, enum.Enum):
        return "choice"
    return "text"


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Iterator[dict[str, object]]:
    """A store with one completed session of sub-0001 and its outcomes, CSV inputs, hostile
    paths; the user data folder and default store point into the temporary folder."""
    tmp = tmp_path_factory.mktemp("hostile")
    saved = {k: os.environ.get(k) for k in ("ASNEEDED_STORE", "XDG_DATA_HOME")}
    os.environ["ASNEEDED_STORE"] = str(tmp / "store.db")
    os.environ["XDG_DATA_HOME"] = str(tmp / "data")
    cwd = Path.cwd()
    work = tmp / "cwd"
    work.mkdir()
    os.chdir(work)  # default output folders (report-session-1, ...) land here
    try:
        ran = run(
            ["session", "run", "--patient-preset", "isci-moderate", "--minutes", "1", "--no-ticks"],
            timeout_s=120,
        )
        assert ran.code == 0, ran
        ran = run(["outcomes", "record", "sub-0001", "--visit", "baseline", "--arat", "20"])
        assert ran.code == 0, ran
        ran = run(["emken", "experiment", "--out", str(tmp / "exp")])
        assert ran.code == 0, ran
        ran = run(  # trial 1, for the trial commands
            ["trial", "run", "--patients", "5", "--sessions", "1", "--minutes", "10", "--dof",
             "elbow"],
            timeout_s=120,
        )  # fmt: skip
        assert ran.code == 0, ran
        participants = tmp / "participants.csv"
        participants.write_text(
            "code,age,arat\n"
            + "".join(f"sub-{i:04d},{30 + 3 * i},{5 + 4 * i}\n" for i in range(1, 11))
        )
        existing_file = tmp / "a-file.txt"
        existing_file.write_text("not a folder\n")
        folder = tmp / "a-folder"
        folder.mkdir()
        readonly = readonly_folder(tmp)
        paths = [
            str(existing_file),
            str(folder),
            str(tmp / "missing" / "deeper" / "out.png"),
            str(existing_file / "inside"),
            str(tmp / ("n" * 300)),
            str(tmp / "ünïcödé 名前.png"),
            "",
            str(tmp / "nonexistent" / "s.json"),
        ]
        if readonly is not None:
            paths += [str(readonly), str(readonly / "x.png")]
        yield {
            "tmp": tmp,
            "store": str(tmp / "store.db"),
            "csv": str(tmp / "exp" / "baseline.csv"),
            "participants": str(participants),
            "paths": paths,
        }
    finally:
        os.chdir(cwd)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sweep_file(tmp: Path) -> str:
    path = tmp / "sweep.toml"
    if not path.exists():
        path.write_text(
            "replications = 1\n[design]\npatients = 4\nsessions = 1\n"
            '[parameters]\n"aan.r_star_scale" = [1.0, 2.0]\n'
        )
    return str(path)


def _base(command: str, w: dict[str, object]) -> tuple[list[str], dict[str, str | None]]:
    """Positional values and options of a valid, bounded call of ``command``."""
    tmp = w["tmp"]
    out = str(tmp / "out" / command.replace(" ", "-"))
    table: dict[str, tuple[list[str], dict[str, str | None]]] = {
        "emken simulate": ([], {"--scenario": "fig2", "--steps": "60"}),
        "emken scenarios": ([], {}),
        "emken identify": ([w["csv"]], {}),
        "emken experiment": ([], {"--out": out}),
        "emken demo": ([], {"--out": out}),
        "session run": (
            [],
            {
                "--patient-preset": "isci-moderate",
                "--minutes": "0.05",
                "--sessions": "1",
                "--no-ticks": None,
            },
        ),
        "session show": (["1"], {}),
        "sessions list": ([], {}),
        "exo subjects": ([], {"--trials": "1"}),
        "report session": (["1"], {"--out": out}),
        "report patient": (["sub-0001"], {"--out": out}),
        "report study": ([], {"--out": out}),
        "outcomes record": (["sub-0001"], {"--visit": "post", "--arat": "21"}),
        "outcomes show": (["sub-0001"], {}),
        "study assign": (
            [w["participants"]],
            {"--factors": "age", "--bins": "age=40,55", "--seed": "0"},
        ),
        "store check": ([], {}),
        "population show": (["frullo-isci"], {"--n": "3", "--seed": "0"}),
        "population spread": (["frullo-isci"], {"--n": "2", "--minutes": "1", "--dof": "elbow"}),
        "trial run": (
            [],
            {"--patients": "5", "--sessions": "1", "--minutes": "10", "--dof": "elbow"},
        ),
        "trial resume": (["1"], {}),
        "trial show": (["1"], {}),
        "trial list": ([], {}),
        "trial null-check": ([], {"--replications": "1"}),
        "trial power": (
            [],
            {
                "--patients-per-group": "2",
                "--replications": "1",
                "--sessions": "1",
                "--workers": "0",
            },
        ),
        "trial plan": ([], {}),
        "sweep": ([_sweep_file(tmp)], {"--workers": "0"}),
        "study list": ([], {}),
        "study show": (["1"], {}),
        "study resume": (["1"], {"--workers": "0"}),
        "report trial": (["1"], {"--out": out}),
        "console": ([], {"--port": str(_free_port())}),  # serving is stubbed (HEAVY)
    }
    args, opts = table[command]
    return list(args), dict(opts)


def _argv(args: list[str], opts: dict[str, str | None]) -> list[str]:
    argv = list(args)
    for opt, value in opts.items():
        argv += [opt] if value is None else [opt, value]
    return argv


def _values(kind: str, w: dict[str, object]) -> list[str]:
    return {
        "int": INTS,
        "float": FLOATS,
        "text": TEXTS,
        "choice": TEXTS[:6],
        "path": [*w["paths"], *TEXTS[:4]],
    }[kind]


def _cases(command: str, w: dict[str, object]) -> Iterator[tuple[str, str, list[str]]]:
    """(parameter, value, argv) for every non-flag parameter of ``command``."""
    args, opts = _base(command, w)
    positional = 0
    for param in COMMANDS[command].params:
        kind = _kind(param)
        is_option = bool(getattr(param, "opts", None)) and param.opts[0].startswith("-")
        if kind == "flag":
            continue
        name = param.opts[0] if is_option else param.name
        for value in _values(kind, w):
            if (command, name) in LONG_WORK and value in HUGE:
                continue
            if is_option:
                o = dict(opts)
                for alias in param.opts:
                    o.pop(alias, None)
                o[name] = value
                yield name, value, _argv(args, o)
            else:
                a = list(args)
                a[positional] = value
                yield name, value, _argv(a, opts)
        if not is_option:
            positional += 1


def _stubbed(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    def reached_the_work(*args: object, **kwargs: object) -> typing.NoReturn:
        raise typer.Exit(0)

    def no_rendering(self: object, fname: object, *args: object, **kwargs: object) -> None:
        Path(os.fspath(fname)).write_bytes(b"")  # figures are drawn and checked elsewhere

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", no_rendering)

    for module, attr in HEAVY.get(command, []):
        mod = __import__(module, fromlist=[attr])
        monkeypatch.setattr(mod, attr, reached_the_work)


def test_every_command_has_a_base(world) -> None:
    missing = []
    for command in COMMANDS:
        if command in SKIPPED:
            continue
        try:
            _base(command, world)
        except KeyError:
            missing.append(command)
    assert not missing, f"give these commands a valid, bounded base call in _base: {missing}"


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in SKIPPED])
def test_hostile_values_end_cleanly(command: str, world, monkeypatch) -> None:
    _stubbed(command, monkeypatch)
    args, opts = _base(command, world)
    base = run([*command.split(), *_argv(args, opts)], timeout_s=60)
    assert base.code == 0 and not check_clean_end(base), f"the base call must succeed: {base}"
    failures, fixed = [], []
    started = time.perf_counter()
    for name, value, argv in _cases(command, world):
        ran = run([*command.split(), *argv], timeout_s=30)
        problems = check_clean_end(ran, QUIET_CODES.get(command, frozenset()))
        if _elsewhere(command, name, value):
            if not problems:
                fixed.append(f"{name}={value[:40]!r}")
            continue
        if problems:
            last = (ran.err.strip().splitlines() or [""])[-1][:240]
            failures.append(
                f"{name}={value[:40]!r}: {', '.join(problems)}: {last} {ran.warnings[:2]}"
            )
    elapsed = time.perf_counter() - started
    assert not failures, f"{len(failures)} hostile value(s) of {command}:\n" + "\n".join(failures)
    assert not fixed, f"{command}: fixed now, remove from ELSEWHERE: {fixed}"
    assert elapsed < 40, f"{command}: {elapsed:.0f} s; bound its base call"


# ------------------------------------------------------------------ the documented ranges
def _seed_and_id_params() -> Iterator[tuple[str, str, object]]:
    for command, cmd in COMMANDS.items():
        for param in cmd.params:
            opts = getattr(param, "opts", [])
            if "--seed" in opts:
                yield command, "--seed", param
            elif param.name.endswith("_id"):
                yield command, param.name, param


#: Commands of other modules that do not yet take the shared ranges of apps/cli/options.py.
_NOT_YET: dict[tuple[str, str], str] = {}


@pytest.mark.parametrize(
    ("command", "name", "param"),
    [
        pytest.param(
            c,
            n,
            p,
            id=f"{c} {n}",
            marks=[pytest.mark.xfail(strict=True, reason=_NOT_YET[(c, n)])]
            if (c, n) in _NOT_YET
            else [],
        )
        for c, n, p in _seed_and_id_params()
    ],
)
def test_every_seed_and_id_takes_the_documented_range(command, name, param) -> None:
    """Every --seed is 0 to SEED_MAX and every id 1 to ID_MAX, checked by the parser."""
    from asneeded.apps.cli import options

    assert (options.SEED_MAX, options.ID_MAX) == (SEED_MAX, ID_MAX)
    lo, hi = (0, SEED_MAX) if name == "--seed" else (1, ID_MAX)
    assert (param.min, param.max) == (lo, hi)


# ------------------------------------------------------------------------------ hypothesis
@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    option=st.sampled_from(["--g-h", "--k", "--f-h", "--lambda-r", "--impairment", "--m"]),
    value=st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=30),
)
def test_simulate_takes_any_number_or_text_cleanly(option, value, world) -> None:
    text = repr(value) if isinstance(value, float) else value
    if text.startswith("-") and not isinstance(value, float):
        text = " " + text  # a text starting with '-' reads as an option: keep it a value
    ran = run(["emken", "simulate", "-s", "fig4-aan", "--steps", "60", option, text])
    assert not check_clean_end(ran), ran


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    p_best=st.floats(allow_nan=True, allow_infinity=True),
    seed=st.integers(min_value=-(2**70), max_value=2**70),
    groups=st.text(alphabet="AB,ST ", max_size=8),
)
def test_assign_takes_any_p_best_seed_and_groups_cleanly(p_best, seed, groups, world) -> None:
    ran = run(
        [
            "study",
            "assign",
            world["participants"],
            "--factors",
            "age,arat",
            "--bins",
            "age=40,55",
            "--bins",
            "arat=20,35",
            "--p-best",
            repr(p_best),
            f"--seed={seed}",
            f"--groups={groups}",
        ]
    )
    assert not check_clean_end(ran), ran
