"""Outputs: atomic, whole or not at all, umask permissions, symlinks followed, stale temporaries swept."""

import errno
import os
import subprocess
import sys

import numpy as np
import pytest

from lavctl import LavctlError, fileio
from lavctl.fileio import atomic_path, write_columns_csv


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("good\n")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "good\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_columns_csv(tmp_path):
    path = write_columns_csv(tmp_path / "c.csv", {"t_s": np.array([0.0, 0.5]), "x_m": np.array([1.0, 2.0])})
    assert path.read_text().splitlines() == ["t_s,x_m", "0.0,1.0", "0.5,2.0"]


# --- permissions, symbolic links, stale temporaries -------------------------------------

@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield 0o027
    os.umask(old)


def test_written_files_and_folders_get_the_umask_permissions(tmp_path, umask_027):
    # mkstemp and mkdtemp make 0600 and 0700; a plain open() and mkdir under umask 027 give 0640 and 0750.
    path = write_columns_csv(tmp_path / "c.csv", {"t_s": np.array([0.0])})
    assert path.stat().st_mode & 0o777 == 0o640
    assert fileio.make_temp_dir(tmp_path, "r").stat().st_mode & 0o777 == 0o750
    with fileio.whole_folder(tmp_path / "new") as stage:
        (stage / "a.csv").write_text("a\n")
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o750
    assert (tmp_path / "new" / "a.csv").stat().st_mode & 0o777 == 0o640


def test_umask_is_read_without_being_changed(umask_027):
    assert fileio.umask() == 0o027
    assert fileio.umask() == 0o027


def test_an_output_symlink_is_followed_and_kept(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "a.csv").write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to("runs/a.csv")
    assert fileio.check_output_file(link) == tmp_path / "runs" / "a.csv"
    with fileio.atomic_path(link) as tmp:
        tmp.write_text("new\n")
    assert link.is_symlink() and os.readlink(link) == "runs/a.csv"
    assert (tmp_path / "runs" / "a.csv").read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "runs"]


def test_a_dangling_output_symlink_creates_its_target(tmp_path):
    link = tmp_path / "link.csv"
    link.symlink_to("made.csv")
    write_columns_csv(link, {"x": np.array([1.0])})
    assert link.is_symlink() and (tmp_path / "made.csv").read_text().startswith("x\n")


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


def test_temporaries_of_a_killed_process_are_swept_and_live_ones_kept(tmp_path):
    dead = _dead_pid()
    host = fileio.temp_prefix("x").split(".lavctl-")[1].rsplit("-", 2)[0]
    stale_file = tmp_path / f".out.csv.lavctl-{host}-{dead}-abc.csv.tmp"
    stale_dir = tmp_path / f".out.csv.lavctl-{host}-{dead}-def"
    live = tmp_path / f".out.csv.lavctl-{host}-1-ghi.csv.tmp"  # pid 1 is alive
    other_host = tmp_path / f".out.csv.lavctl-elsewhere-{dead}-jkl.csv.tmp"  # may be alive on its own host
    users = tmp_path / ".out.csv.notes"
    stale_file.write_text("half")
    stale_dir.mkdir()
    (stale_dir / "lavctl_fun.c").write_text("int x;")
    for p in (live, other_host, users):
        p.write_text("keep")
    write_columns_csv(tmp_path / "out.csv", {"x": np.array([1.0])})
    assert not stale_file.exists() and not stale_dir.exists()
    assert live.exists() and other_host.exists() and users.exists()


def test_a_write_fault_leaves_the_old_file_and_names_the_file(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("good\n")
    with pytest.raises(OSError) as info:
        with fileio.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a write() on a full disk raises it
    assert info.value.filename == str(target)
    assert target.read_text() == "good\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


# --- checks --------------------------------------------------------------------------------

def test_check_output_file_refuses_a_hard_link_of_an_input(tmp_path):
    (tmp_path / "m.toml").write_text("x")
    os.link(tmp_path / "m.toml", tmp_path / "h.toml")
    with pytest.raises(LavctlError, match=r"--out .*h\.toml: refusing to overwrite an input file"):
        fileio.check_output_file(tmp_path / "h.toml", inputs=[tmp_path / "m.toml"], option="--out")
    assert fileio.check_output_file(tmp_path / "new.csv", inputs=[tmp_path / "m.toml"]) == tmp_path / "new.csv"


def test_check_output_dir_refuses_a_folder_holding_an_input_only_where_it_is_replaced(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "g.toml").write_text("x")
    with pytest.raises(LavctlError, match="holds the input file"):
        fileio.check_output_dir(tmp_path / "r", inputs=[tmp_path / "r" / "g.toml"])
    assert fileio.check_output_dir(tmp_path / "r", inputs=[tmp_path / "r" / "g.toml"], replace=False) == tmp_path / "r"


def test_check_output_dir_follows_a_symlinked_folder(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to("real")
    assert fileio.check_output_dir(tmp_path / "link") == tmp_path / "real"


# --- multi-file outputs: whole or not at all ------------------------------------------------

def _state(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_whole_folder_puts_back_every_file_when_a_move_fails(tmp_path, monkeypatch):
    dest = tmp_path / "d"
    dest.mkdir()
    (dest / "a.csv").write_text("old a\n")
    (dest / "b.csv").write_text("old b\n")
    (dest / "notes.txt").write_text("mine\n")
    before = _state(dest)
    real = os.replace
    moved_in = []

    def replace(src, dst):
        if str(dst) == str(dest / "b.csv") and not moved_in[-1:] == ["fault"]:  # the second file's move in, once
            moved_in.append("fault")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
        moved_in.append(dst)
        return real(src, dst)

    with pytest.raises(OSError):
        with fileio.whole_folder(dest) as stage:
            (stage / "a.csv").write_text("new a\n")
            (stage / "b.csv").write_text("new b\n")
            monkeypatch.setattr(fileio.os, "replace", replace)
    monkeypatch.undo()
    assert any(str(d) == str(dest / "a.csv") for d in moved_in)  # the fault came after a file had moved in
    assert _state(dest) == before  # and that file was put back


def test_whole_folder_creates_nothing_when_the_writing_fails(tmp_path):
    with pytest.raises(RuntimeError):
        with fileio.whole_folder(tmp_path / "new") as stage:
            (stage / "a.csv").write_text("a\n")
            raise RuntimeError("the second experiment failed")
    assert list(tmp_path.iterdir()) == []


# --- the report's folder swap ---------------------------------------------------------------

def _report(folder, text):
    folder.mkdir()
    (folder / "index.html").write_text(text)
    (folder / "figures").mkdir()
    (folder / "figures" / "f.png").write_text(text)


def test_folder_swap_is_atomic_where_the_system_exchanges_paths(tmp_path):
    _report(tmp_path / "rep", "old")
    _report(tmp_path / "new", "new")
    if not fileio._exchange(tmp_path / "new", tmp_path / "rep"):
        pytest.skip("renameat2(RENAME_EXCHANGE) is not available here")
    fileio._exchange(tmp_path / "new", tmp_path / "rep")  # back: the test's own swap comes next
    fileio.replace_folder(tmp_path / "new", tmp_path / "rep")
    assert (tmp_path / "rep" / "index.html").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_folder_swap_interrupted_between_its_steps_restores_the_old_report(tmp_path, monkeypatch):
    _report(tmp_path / "rep", "old")
    _report(tmp_path / "new", "new")
    monkeypatch.setattr(fileio, "_exchange", lambda a, b: False)  # the two-step swap, as without renameat2
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:  # the old report is aside; the new one is not in yet
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(fileio.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        fileio.replace_folder(tmp_path / "new", tmp_path / "rep")
    monkeypatch.undo()
    assert (tmp_path / "rep" / "index.html").read_text() == "old"
    assert (tmp_path / "rep" / "figures" / "f.png").read_text() == "old"


def test_a_swap_killed_between_its_steps_is_undone_by_the_next_run(tmp_path):
    # SIGKILL leaves the old report aside and nothing at its path; the next build puts it back first.
    host = fileio.temp_prefix("x").split(".lavctl-")[1].rsplit("-", 2)[0]
    dead = _dead_pid()
    _report(tmp_path / f".rep.lavctl-{host}-{dead}-old", "old")
    _report(tmp_path / f".rep.lavctl-{host}-{dead}-abcd", "half")
    fileio.recover_folder(tmp_path / "rep")
    assert (tmp_path / "rep" / "index.html").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_report_swap_keeps_the_users_files_and_follows_a_symlinked_folder(tmp_path):
    from lavctl.report import _swap_into_place

    _report(tmp_path / "real", "old")
    (tmp_path / "real" / "README.md").write_text("mine")
    (tmp_path / "link").symlink_to("real")
    _report(tmp_path / "new", "new")
    target = fileio.check_output_dir(tmp_path / "link")
    _swap_into_place(tmp_path / "new", target)
    assert (tmp_path / "link").is_symlink()
    assert (tmp_path / "real" / "index.html").read_text() == "new"  # the old report is not left at the target
    assert (tmp_path / "real" / "README.md").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_a_legal_250_character_output_name_is_written_and_its_stale_temporaries_found(tmp_path):
    from lavctl.fileio import stale_temporaries, temp_prefix

    name = "f" * 246 + ".csv"  # 250 bytes: legal, and the temporary's name once was not (ENAMETOOLONG after the work)
    path = write_columns_csv(tmp_path / name, {"t_s": np.arange(3.0)})
    assert path.read_text().splitlines()[0] == "t_s" and [p.name for p in tmp_path.iterdir()] == [name]
    # A temporary a killed process left for it is still recognised as that name's, and only that name's.
    dead = tmp_path / (temp_prefix(name).replace(f"-{os.getpid()}-", "-999999999-") + "x.tmp")
    dead.write_text("")
    assert stale_temporaries(tmp_path, name) == [dead] and stale_temporaries(tmp_path, "other.csv") == []
