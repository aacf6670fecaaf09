"""The run folder's write guard: every write addressed to a run folder stays inside it."""

from __future__ import annotations

import pytest

from pipeline import runfolder
from pipeline.errors import RunFolderError


def test_a_write_through_a_planted_link_out_of_the_run_folder_is_refused(tmp_path):
    run = runfolder.prepare(tmp_path / "run")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (run / "cases").mkdir()
    (run / "cases" / "good").symlink_to(outside, target_is_directory=True)
    with pytest.raises(RunFolderError, match="expected a write inside the run folder") as err:
        runfolder.write_text(run / "cases" / "good" / "points.csv", "x\n")
    assert str(outside) in str(err.value)
    assert not any(outside.iterdir()), "nothing may be written where the link leads"


def test_writes_inside_a_run_folder_and_outside_any_are_made(tmp_path):
    run = runfolder.prepare(tmp_path / "run")
    (run / "cases").mkdir()
    # a link that stays inside the run folder is fine
    (run / "cases" / "a").mkdir()
    (run / "cases" / "b").symlink_to(run / "cases" / "a", target_is_directory=True)
    runfolder.write_text(run / "cases" / "b" / "x.txt", "b\n")
    assert (run / "cases" / "a" / "x.txt").read_text() == "b\n"
    runfolder.write_text(run / "cases" / "c" / "deep" / "y.txt", "c\n")
    runfolder.write_text(tmp_path / "plain" / "z.txt", "z\n")  # no run folder above: not this guard's
    assert (tmp_path / "plain" / "z.txt").read_text() == "z\n"


def test_the_run_folder_itself_may_be_a_link(tmp_path):
    real = tmp_path / "disk" / "run"
    runfolder.prepare(real)
    (tmp_path / "run").symlink_to(real, target_is_directory=True)
    runfolder.write_text(tmp_path / "run" / "report.md", "r\n")
    assert (real / "report.md").read_text() == "r\n"
