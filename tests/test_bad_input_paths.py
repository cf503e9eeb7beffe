"""Bad output paths, refused before any work: one line naming the option and path, exit 1, nothing touched.

Each case runs ``lavctl.cli.main`` in a fresh folder holding a model copy, a gains
file, a data file, a folder, a named pipe and a hard link and a symbolic link to the
model, and hashes that folder before and after: a refusal changes no file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
from pathlib import Path

import pytest

from lavctl import fileio
from lavctl.cli import main

from .conftest import PROTOTYPE, REPO

DATA = REPO / "tests" / "data" / "roll_steps_example.csv"
GAINS = "[pitch]\nkp = 0.08\nkd = 0.02\n[roll]\nkp = 0.08\nkd = 0.02\n[yaw]\nkp = 0.05\nkd = 0.02\n"


def tree_state(folder: Path) -> dict:
    """Every entry under ``folder``: the hash of a regular file, the kind of anything else (a pipe is not read)."""
    state = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            path = Path(root, name)
            st = os.lstat(path)
            if stat.S_ISREG(st.st_mode):
                state[str(path.relative_to(folder))] = hashlib.sha256(path.read_bytes()).hexdigest()
            else:
                state[str(path.relative_to(folder))] = (stat.S_IFMT(st.st_mode), os.readlink(path)
                                                        if stat.S_ISLNK(st.st_mode) else None)
    return state


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A folder with the inputs and the awkward outputs every case draws on; the current folder."""
    (tmp_path / "m.toml").write_bytes(PROTOTYPE.read_bytes())
    (tmp_path / "g.toml").write_text(GAINS)
    shutil.copyfile(DATA, tmp_path / "d.csv")
    (tmp_path / "sub").mkdir()
    (tmp_path / "afile").write_text("not a folder\n")
    os.mkfifo(tmp_path / "fifo")
    os.link(tmp_path / "m.toml", tmp_path / "hard.toml")
    os.symlink("m.toml", tmp_path / "soft.toml")
    (tmp_path / "inside").mkdir()
    (tmp_path / "inside" / "m2.toml").write_bytes(PROTOTYPE.read_bytes())
    (tmp_path / "inside" / "g2.toml").write_text(GAINS)
    (tmp_path / "syn").mkdir()
    os.mkfifo(tmp_path / "syn" / "yaw_steps.csv")
    (tmp_path / "syn2").mkdir()
    (tmp_path / "syn2" / "yaw_steps.csv").mkdir()
    (tmp_path / "ro").mkdir()
    (tmp_path / "syn3").mkdir()
    (tmp_path / "syn3" / "yaw_steps.csv").write_bytes(PROTOTYPE.read_bytes())  # a model file by that name
    monkeypatch.chdir(tmp_path)
    return tmp_path


SIM = ["simulate", "--pattern", "1", "--duration", "0.1", "--model", "m.toml"]
TUNE = ["tune", "pitch", "--model", "m.toml"]
REPORT = ["report", "--model", "m.toml"]
IDENT = ["identify", "d.csv", "--axis", "roll", "--model", "m.toml"]
SYNTH = ["synth-leg-data", "--axis", "yaw", "--duration", "2", "--model", "m.toml"]

# (id, argv, words the one line must contain)
CASES = [
    ("simulate-empty", SIM + ["--out", ""], ["--out ''", "empty path"]),
    ("simulate-dot", SIM + ["--out", "."], ["--out .", "names a folder"]),
    ("simulate-dotdot", SIM + ["--out", ".."], ["--out ..", "names a folder"]),
    ("simulate-trailing-slash", SIM + ["--out", "new/"], ["--out new/", "names a folder"]),
    ("simulate-existing-folder", SIM + ["--out", "sub"], ["--out sub", "is a directory"]),
    ("simulate-missing-folder", SIM + ["--out", "nope/x.csv"], ["--out nope/x.csv", "does not exist"]),
    ("simulate-parent-is-a-file", SIM + ["--out", "afile/x.csv"], ["--out afile/x.csv", "afile is not a folder"]),
    ("simulate-out-is-the-model", SIM + ["--out", "m.toml"], ["--out m.toml", "input file", "m.toml"]),
    ("simulate-out-hard-link-of-model", SIM + ["--out", "hard.toml"], ["--out hard.toml", "input file"]),
    ("simulate-out-symlink-to-model", SIM + ["--out", "soft.toml"], ["--out soft.toml", "input file"]),
    ("simulate-out-model-by-other-spelling", SIM + ["--out", "sub/../m.toml"], ["--out sub/../m.toml", "input file"]),
    ("simulate-out-is-the-gains", SIM + ["--gains", "g.toml", "--out", "g.toml"], ["--out g.toml", "input file"]),
    ("simulate-out-fifo", SIM + ["--out", "fifo"], ["--out fifo", "named pipe"]),
    ("simulate-out-device", SIM + ["--out", os.devnull], [f"--out {os.devnull}", "character device"]),
    ("simulate-out-read-only-folder", SIM + ["--out", "ro/x.csv"], ["--out ro/x.csv", "not writable"]),
    ("tune-out-empty", TUNE + ["--out", ""], ["--out ''", "empty path"]),
    ("tune-out-is-the-model", TUNE + ["--out", "m.toml"], ["--out m.toml", "input file"]),
    ("tune-out-is-the-gains", TUNE + ["--gains", "g.toml", "--out", "g.toml"], ["--out g.toml", "input file"]),
    ("tune-out-folder", TUNE + ["--out", "sub"], ["--out sub", "is a directory"]),
    ("tune-out-fifo", TUNE + ["--out", "fifo"], ["--out fifo", "named pipe"]),
    ("report-empty", REPORT + ["--out", ""], ["--out ''", "empty path"]),
    ("report-dot", REPORT + ["--out", "."], ["--out .: is the current folder"]),
    ("report-dotdot", REPORT + ["--out", ".."], ["--out ..: is the current folder or holds it"]),
    ("report-cwd-absolute", REPORT + ["--out", "<cwd>"], ["is the current folder"]),
    ("report-a-file", REPORT + ["--out", "afile"], ["--out afile", "not a directory"]),
    ("report-a-fifo", REPORT + ["--out", "fifo"], ["--out fifo", "named pipe"]),
    ("report-holds-the-model", ["report", "--model", "inside/m2.toml", "--out", "inside"],
     ["--out inside", "holds the input file inside/m2.toml"]),
    ("report-holds-the-gains", REPORT + ["--gains", "inside/g2.toml", "--out", "inside"],
     ["holds the input file inside/g2.toml"]),
    ("report-missing-parent", REPORT + ["--out", "nope/rep"], ["--out nope/rep", "does not exist"]),
    ("report-read-only-folder", REPORT + ["--out", "ro/rep"], ["--out ro/rep", "not writable"]),
    ("identify-write-model-is-the-data", IDENT + ["--write-model", "d.csv"], ["--write-model d.csv", "input file"]),
    ("identify-write-model-is-the-model", IDENT + ["--write-model", "hard.toml"], ["--write-model hard.toml",
                                                                                  "input file"]),
    ("identify-plot-is-the-data", IDENT + ["--plot", "d.csv"], ["--plot d.csv", "input file"]),
    ("identify-write-model-empty", IDENT + ["--write-model", ""], ["--write-model ''", "empty path"]),
    ("identify-plot-empty", IDENT + ["--plot", ""], ["--plot ''", "empty path"]),
    ("identify-plot-same-as-model-out", IDENT + ["--write-model", "new.png", "--plot", "new.png"],
     ["--plot new.png", "--write-model"]),
    ("identify-write-model-missing-folder", IDENT + ["--write-model", "nope/x.toml"], ["--write-model nope/x.toml",
                                                                                      "does not exist"]),
    ("identify-plot-folder", IDENT + ["--plot", "sub"], ["--plot sub", "is a directory"]),
    ("identify-write-model-fifo", IDENT + ["--write-model", "fifo"], ["--write-model fifo", "named pipe"]),
    ("synth-empty", SYNTH[:1] + [""] + SYNTH[1:], ["DIR ''", "empty path"]),
    ("synth-a-file", SYNTH[:1] + ["afile"] + SYNTH[1:], ["DIR afile", "not a directory"]),
    ("synth-a-fifo", SYNTH[:1] + ["fifo"] + SYNTH[1:], ["DIR fifo", "named pipe"]),
    ("synth-missing-parent", SYNTH[:1] + ["nope/syn"] + SYNTH[1:], ["DIR nope/syn", "does not exist"]),
    ("synth-read-only", SYNTH[:1] + ["ro"] + SYNTH[1:], ["DIR ro", "not writable"]),
    ("synth-file-is-a-fifo", SYNTH[:1] + ["syn"] + SYNTH[1:] + ["--force", "--profiles", "steps"],
     ["syn/yaw_steps.csv", "named pipe"]),
    ("synth-file-is-a-folder", SYNTH[:1] + ["syn2"] + SYNTH[1:] + ["--force", "--profiles", "steps"],
     ["syn2/yaw_steps.csv", "is a directory"]),
    ("synth-file-is-the-model", ["synth-leg-data", "syn3", "--axis", "yaw", "--profiles", "steps", "--force",
                                 "--model", "syn3/yaw_steps.csv"], ["DIR syn3/yaw_steps.csv", "input file"]),
]


@pytest.mark.parametrize("argv,words", [pytest.param(a, w, id=i) for i, a, w in CASES])
def test_bad_output_path_is_refused_before_any_work(workdir, monkeypatch, capsys, argv, words):
    argv = [str(workdir) if a == "<cwd>" else a for a in argv]
    real_access = os.access

    def access(path, mode, *a, **k):  # a read-only folder, even for root (who passes every permission check)
        if Path(path).resolve() == workdir / "ro" and mode & os.W_OK:
            return False
        return real_access(path, mode, *a, **k)

    monkeypatch.setattr(fileio.os, "access", access)
    before = tree_state(workdir)
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lavctl: error: "), err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert "Traceback" not in err
    assert tree_state(workdir) == before


def test_synth_leg_data_into_the_current_folder_adds_its_files(workdir, capsys):
    # "." is refused where a folder is replaced whole (the report), not where files are added to it.
    before = tree_state(workdir)
    assert main(["synth-leg-data", ".", "--axis", "yaw", "--profiles", "steps", "--duration", "2", "--seed", "3",
                 "--model", "m.toml"]) == 0
    after = tree_state(workdir)
    assert set(after) - set(before) == {"yaw_steps.csv"}
    assert {k: v for k, v in after.items() if k in before} == before


def test_simulate_out_through_a_symlink_writes_the_target_and_keeps_the_link(workdir, capsys):
    (workdir / "runs").mkdir()
    (workdir / "runs" / "a.csv").write_text("old\n")
    os.symlink("runs/a.csv", workdir / "link.csv")
    assert main(SIM + ["--out", "link.csv"]) == 0
    assert os.readlink(workdir / "link.csv") == "runs/a.csv"
    assert (workdir / "runs" / "a.csv").read_text().startswith("t_s,")
    assert sorted(p.name for p in (workdir / "runs").iterdir()) == ["a.csv"]  # no temporary left beside it
