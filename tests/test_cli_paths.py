"""The output-path checks every command that writes uses (``asneeded.apps.cli.paths``)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pytest

from asneeded._validation import ParameterError
from asneeded.apps.cli.paths import (
    PLOT_SUFFIXES,
    input_file,
    output_file,
    output_folder,
    plot_file,
)


def test_folders(tmp_path, readonly) -> None:
    (tmp_path / "f").write_text("")
    assert output_folder(tmp_path / "new" / "deeper", "--out") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not created
    assert output_folder(tmp_path, "--out") == tmp_path
    for bad, what in (
        (tmp_path / "f", "existing file"),
        (tmp_path / "f" / "x", "is a file"),
        (readonly, "cannot write"),
        (readonly / "x" / "y", "cannot write"),
        (tmp_path / ("n" * 300), "longer than"),
        ("a\x00b", "NUL"),
    ):
        with pytest.raises(ParameterError, match=what) as err:
            output_folder(bad, "--out")
        assert str(err.value).startswith("--out ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f", "read-only"]  # no probe left


def test_files(tmp_path, readonly) -> None:
    (tmp_path / "f.csv").write_text("kept\n")
    assert output_file(tmp_path / "f.csv", "--csv") == tmp_path / "f.csv"
    assert (tmp_path / "f.csv").read_text() == "kept\n"  # opened to check, not written
    assert output_file(tmp_path / "a" / "b.csv", "--csv") == tmp_path / "a" / "b.csv"
    for bad, kw, what in (
        (tmp_path, {}, "is a folder"),
        (readonly / "x.csv", {}, "cannot write"),
        (tmp_path / "a" / "b.json", {"create_folders": False}, "does not exist"),
        (tmp_path / "x.txt", {"suffixes": (".csv",)}, "'.txt'"),
        (tmp_path / "x", {"suffixes": (".csv",)}, "no suffix"),
    ):
        with pytest.raises(ParameterError, match=what):
            output_file(bad, "--csv", **kw)
    link = tmp_path / "dangling.csv"
    link.symlink_to(tmp_path / "nowhere" / "x")
    with pytest.raises(ParameterError, match="broken symbolic link"):
        output_file(link, "--csv")


def test_plot_suffixes_are_the_ones_matplotlib_writes(tmp_path) -> None:
    assert {".png", ".pdf", ".svg"} <= set(PLOT_SUFFIXES)
    fig, ax = plt.subplots(figsize=(1, 1))
    ax.plot([0, 1])
    for suffix in PLOT_SUFFIXES:
        path = plot_file(tmp_path / f"fig{suffix.upper()}")  # case-insensitive
        fig.savefig(path)
        assert path.stat().st_size > 0
    plt.close(fig)
    with pytest.raises(ParameterError, match=r"--plot .*a\.txt.*'\.txt'"):
        plot_file(tmp_path / "a.txt")


def test_input_file(tmp_path) -> None:
    (tmp_path / "p.csv").write_text("code\n")
    assert input_file(tmp_path / "p.csv", "CSV") == tmp_path / "p.csv"
    for bad, what in ((tmp_path, "folder"), (tmp_path / "missing.csv", "no such file")):
        with pytest.raises(ParameterError, match=what):
            input_file(bad, "CSV")
