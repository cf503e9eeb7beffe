"""Faults: a full disk, a read-only folder, a closed or full stdout, SIGINT and SIGTERM, an unusable compile cache.

Each ends with one line on stderr and a non-zero exit, no traceback, no temporary
left (in the output folder, the system temp, the compile cache), and nothing
already written damaged. Disk and permission faults are injected through the
write path; signals are sent to a subprocess mid-run.
"""

from __future__ import annotations

import errno
import hashlib
import os
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import pytest

from lavctl import LavctlWarning, codegen, fileio
from lavctl.cli import main

from .conftest import REPO

#: Longest wait for a subprocess to reach the point where it is interrupted, s (a compile takes about 5 s).
REACH_S = 120.0


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir")
            for p in sorted(folder.rglob("*"))}


def _one_error_line(err: str) -> str:
    """The one line that says how the command ended; the compile notice before it is progress, not an error."""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("lavctl: compiling ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- injected disk and permission faults, in-process ---------------------------------------

def _fail_replace_onto(monkeypatch, target: Path, code: int):
    """Make the first move of a finished file onto ``target`` fail as a full or read-only disk would."""
    real = os.replace
    failed = []

    def replace(src, dst):
        if not failed and os.path.realpath(dst) == os.path.realpath(target):
            failed.append(dst)
            raise OSError(code, os.strerror(code))  # no file name, as write() gives none
        return real(src, dst)

    monkeypatch.setattr(fileio.os, "replace", replace)


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS])
def test_simulate_out_on_a_full_or_read_only_disk_keeps_the_old_file(tmp_path, monkeypatch, capsys, code):
    out = tmp_path / "flight.csv"
    out.write_text("the previous flight\n")
    _fail_replace_onto(monkeypatch, out, code)
    assert main(["simulate", "--pattern", "1", "--duration", "0.05", "--out", str(out)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line == f"lavctl: error: {out}: {os.strerror(code)}"
    assert out.read_text() == "the previous flight\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.csv"]


def test_synth_leg_data_in_a_folder_it_may_not_write_is_one_line(tmp_path, monkeypatch, capsys):
    real = tempfile.mkdtemp

    def mkdtemp(*args, dir=None, **kwargs):  # EACCES as a non-root user in a folder of someone else's gets
        if dir is not None and Path(dir).resolve() == tmp_path.resolve():
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.path.join(dir, "x"))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(fileio.tempfile, "mkdtemp", mkdtemp)
    before = _tree(tmp_path)
    assert main(["synth-leg-data", str(tmp_path / "syn"), "--axis", "yaw", "--duration", "2", "--seed", "1"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"lavctl: error: {tmp_path}") and "Permission denied" in line
    assert _tree(tmp_path) == before


def test_synth_leg_data_disk_full_on_the_second_file_leaves_the_folder_as_it_was(tmp_path, monkeypatch, capsys):
    syn = tmp_path / "syn"
    assert main(["synth-leg-data", str(syn), "--axis", "yaw", "--duration", "2", "--seed", "1"]) == 0
    (syn / "notes.txt").write_text("mine\n")
    capsys.readouterr()
    before = _tree(tmp_path)
    _fail_replace_onto(monkeypatch, syn / "yaw_steps.csv", errno.ENOSPC)  # moved in second (sorted names)
    assert main(["synth-leg-data", str(syn), "--axis", "yaw", "--duration", "2", "--seed", "2", "--force"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "No space left on device" in line and "yaw_steps.csv" in line
    assert _tree(tmp_path) == before  # yaw_sines.csv, already moved in, was put back


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EPIPE, errno.EIO])
@pytest.mark.parametrize("argv", [["params"], ["params", "--json"], ["trim"]])
def test_stdout_fault_is_one_line_and_exit_1(monkeypatch, capsys, argv, code):
    class Broken:
        def write(self, text):
            raise OSError(code, os.strerror(code))

        def flush(self):
            raise OSError(code, os.strerror(code))

    monkeypatch.setattr(sys, "stdout", Broken())
    assert main(argv) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("lavctl: error: standard output: ") and os.strerror(code) in line


# --- subprocesses: stdout full or closed, signals, the compile cache ----------------------

def _env(tmp_path: Path, cache: Path | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp_path / "tmp"), MPLBACKEND="Agg")
    (tmp_path / "tmp").mkdir(exist_ok=True)
    if cache is not None:
        env["LAVCTL_CACHE"] = str(cache)
    return env


def _lavctl(*args) -> list[str]:
    return [sys.executable, "-m", "lavctl", *args]


def test_stdout_on_a_full_device_is_one_line(tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run(_lavctl("params"), stdout=full, stderr=subprocess.PIPE, text=True, env=_env(tmp_path))
    assert proc.returncode == 1
    assert _one_error_line(proc.stderr) == "lavctl: error: standard output: No space left on device (output cut short)"


def test_stdout_closed_by_its_reader_is_one_line(tmp_path):
    proc = subprocess.Popen(_lavctl("params"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(tmp_path))
    proc.stdout.close()  # the reader is gone before the first line is printed (imports take a second)
    err = proc.stderr.read()
    assert proc.wait(timeout=REACH_S) == 1
    assert _one_error_line(err) == "lavctl: error: standard output: Broken pipe (output cut short)"


def test_stdout_closed_from_the_start_is_one_line(tmp_path):
    proc = subprocess.run(_lavctl("params"), stderr=subprocess.PIPE, text=True, env=_env(tmp_path),
                          preexec_fn=lambda: os.close(1))  # as `lavctl params >&-`
    assert proc.returncode == 1
    assert _one_error_line(proc.stderr) == "lavctl: error: standard output: closed (output cut short)"


def _wait_for(predicate, proc, what: str) -> None:
    end = time.monotonic() + REACH_S
    while not predicate():
        assert proc.poll() is None, f"ended before {what}: {proc.stderr.read()}"
        assert time.monotonic() < end, f"never reached {what}"
        time.sleep(0.05)


def _leftovers(*folders: Path) -> list[str]:
    """lavctl temporaries (and generated C) left in any of ``folders``."""
    return [str(p) for f in folders for p in f.rglob("*") if ".lavctl-" in p.name or p.name == "lavctl_fun.c"]


def test_sigterm_during_the_compile_leaves_no_generated_code(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "flight.csv"
    out.write_text("the previous flight\n")
    proc = subprocess.Popen(_lavctl("simulate", "--pattern", "1", "--duration", "120", "--out", str(out)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(tmp_path, cache))
    _wait_for(lambda: any(cache.glob(".build.lavctl-*/lavctl_fun.c")), proc, "the compile")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=REACH_S)
    assert proc.returncode == 143
    assert _one_error_line(err) == "lavctl: terminated (SIGTERM)"
    assert _leftovers(cache, tmp_path / "tmp", tmp_path) == []
    assert out.read_text() == "the previous flight\n"


#: The end of each script below: run its ``command`` as a lavctl subcommand, through cli.main.
AS_COMMAND = """
class Parser:
    def parse_args(self, argv):
        return argparse.Namespace(func=command)

cli.build_parser = Parser
sys.exit(cli.main([]))
"""

SWALLOWED = """
import argparse, signal, sys, time
sys.path.insert(0, sys.argv[1])
from lavctl import cli

def command(args):
    import swallow  # an optional import guarded by a bare except, as python-control's slycot_check
    time.sleep(5)  # the deferred signal is raised here, within 5 ms of the import
    print("finished")  # never reached
    return 0
"""


@pytest.mark.parametrize("signum, code, line", [(signal.SIGTERM, 143, "lavctl: terminated (SIGTERM)"),
                                                (signal.SIGINT, 130, "lavctl: interrupted")])
def test_a_signal_inside_code_that_swallows_exceptions_still_ends_the_command(tmp_path, signum, code, line):
    # The signal arrives inside an import wrapped in `try: ... except: pass`: raised at once it would be
    # swallowed and the command go on (the report once ran to its end after a SIGTERM in python-control's
    # slycot_check); deferred, it ends the command as soon as the import returns.
    (tmp_path / "swallow.py").write_text("try:\n    import inner\nexcept:\n    pass\n")
    (tmp_path / "inner.py").write_text(f"import os, signal, time\nos.kill(os.getpid(), {int(signum)})\n"
                                       "time.sleep(0.2)\n")
    (tmp_path / "run.py").write_text(SWALLOWED + AS_COMMAND)
    proc = subprocess.run([sys.executable, str(tmp_path / "run.py"), str(REPO)], capture_output=True, text=True,
                          cwd=tmp_path, env=dict(_env(tmp_path), PYTHONPATH=str(tmp_path)), timeout=60)
    assert proc.returncode == code and proc.stdout == "", proc.stderr
    assert _one_error_line(proc.stderr) == line


SWALLOWED_ELSEWHERE = """
import argparse, os, signal, sys, time
sys.path.insert(0, sys.argv[1])
from lavctl import cli, fileio

def command(args):
    try:  # a library's bare except that no list names: the signal's exception is swallowed here
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.5)
    except BaseException:
        pass
    with fileio.atomic_path("out.txt") as tmp:  # the command goes on, and tries to commit its output
        tmp.write_text("written after the signal")
    return 0
"""


def test_a_swallowed_signal_commits_no_output_and_still_ends_the_command(tmp_path):
    (tmp_path / "out.txt").write_text("the previous output")
    (tmp_path / "run.py").write_text(SWALLOWED_ELSEWHERE + AS_COMMAND)
    proc = subprocess.run([sys.executable, str(tmp_path / "run.py"), str(REPO)], capture_output=True, text=True,
                          cwd=tmp_path, env=_env(tmp_path), timeout=60)
    assert proc.returncode == 143 and _one_error_line(proc.stderr) == "lavctl: terminated (SIGTERM)", proc.stderr
    assert (tmp_path / "out.txt").read_text() == "the previous output"
    assert _leftovers(tmp_path) == []


@pytest.fixture
def loop_cache(vehicle, tmp_path):
    """A fresh compile cache holding the default closed loop, copied from the shared cache (compiled there
    once, for every test that flies it); empty where the shared cache holds none, so the command compiles."""
    import shutil

    from lavctl import ClosedLoop

    ClosedLoop(vehicle)  # in the shared cache from here on, if it can be written
    cache = tmp_path / "cache"
    cache.mkdir()
    for lib in codegen._cache_dir().glob("lavctl_closed_loop_*.so"):
        shutil.copy2(lib, cache / lib.name)
    return cache


def _maps(proc, folder: Path) -> bool:
    """Whether the process has a library from ``folder`` loaded (Linux's /proc/PID/maps)."""
    try:
        return str(folder) in Path(f"/proc/{proc.pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc/PID/maps to see the flight start")
def test_sigint_mid_flight_keeps_the_old_output_and_leaves_no_temporary(tmp_path, loop_cache):
    cache, out = loop_cache, tmp_path / "flight.csv"
    out.write_text("the previous flight\n")
    proc = subprocess.Popen(_lavctl("simulate", "--pattern", "1", "--duration", "120", "--out", str(out)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(tmp_path, cache))
    # The compiled loop loaded from its cache: it is flying (120 s of flight take about 1 s, a poll 0.05 s).
    _wait_for(lambda: _maps(proc, cache) and not any(cache.glob(".build.*")), proc, "the flight")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=REACH_S)
    assert proc.returncode == 130
    assert _one_error_line(err) == "lavctl: interrupted"
    assert _leftovers(cache, tmp_path / "tmp", tmp_path) == []
    assert out.read_text() == "the previous flight\n"


def _start_report_over_an_old_one(tmp_path, **popen):
    """A ``lavctl report`` into ``tmp_path/rep`` (holding an old report), once its temporary folder exists:
    the folder, its old tree and the process."""
    rep = tmp_path / "rep"
    rep.mkdir()
    (rep / "index.html").write_text("the previous report")
    before = _tree(rep)
    proc = subprocess.Popen(_lavctl("report", "--out", str(rep)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=_env(tmp_path), **popen)
    _wait_for(lambda: any(tmp_path.glob(".rep.lavctl-*/figures")), proc, "the report's temporary folder")
    return rep, before, proc


def test_sigterm_during_the_report_keeps_the_old_report(tmp_path):
    rep, before, proc = _start_report_over_an_old_one(tmp_path)
    time.sleep(1.0)  # into the work
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=REACH_S)
    assert proc.returncode == 143
    assert err.strip().splitlines()[-1] == "lavctl: terminated (SIGTERM)" and "Traceback" not in err
    assert _tree(rep) == before
    assert _leftovers(tmp_path) == []


def test_ctrl_c_to_the_reports_process_group_ends_it_and_its_workers_without_a_traceback(tmp_path):
    # The report forks two workers; Ctrl-C in a terminal signals the whole group. The workers ignore it and
    # are killed by the report, which exits 130 with its one line and keeps the old report.
    rep, before, proc = _start_report_over_an_old_one(tmp_path, start_new_session=True)
    time.sleep(3.0)  # the workers forked and flying
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=REACH_S)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "lavctl: interrupted" and "Traceback" not in err, err
    assert _tree(rep) == before
    assert _leftovers(tmp_path) == []
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):  # no process of the group is left
        os.killpg(proc.pid, 0)


def test_an_unusable_compile_cache_falls_back_with_one_warning_line(tmp_path):
    afile = tmp_path / "cache-is-a-file"
    afile.write_text("")
    proc = subprocess.run(_lavctl("simulate", "--pattern", "1", "--duration", "0.05", "--json"),
                          capture_output=True, text=True, env=_env(tmp_path, afile))
    assert proc.returncode == 0, proc.stderr
    line = _one_error_line(proc.stderr)
    assert line.startswith(f"lavctl: warning: compile cache {afile} cannot be used (it exists and is not a folder)")
    assert '"backend": "compiled"' in proc.stdout
    assert list((tmp_path / "tmp").iterdir()) == []  # the private folder went with the process


# --- the compile cache, in-process ---------------------------------------------------------

def _tiny(name: str = "lavctl_fault_test") -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function(name, [x], [2 * x])


needs_cc = pytest.mark.skipif(codegen._find_compiler() is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("how", ["a file", "under a file", "not writable"])
def test_compile_cache_that_cannot_be_used_falls_back_to_a_private_folder(tmp_path, monkeypatch, how):
    (tmp_path / "f").write_text("")
    cache = {"a file": tmp_path / "f", "under a file": tmp_path / "f" / "c", "not writable": tmp_path / "ro"}[how]
    if how == "not writable":
        cache.mkdir()
        real = tempfile.mkdtemp

        def mkdtemp(*args, dir=None, **kwargs):  # EACCES, as for a user without write permission
            if dir is not None and Path(dir) == cache:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
            return real(*args, dir=dir, **kwargs)

        monkeypatch.setattr(fileio.tempfile, "mkdtemp", mkdtemp)
    monkeypatch.setenv("LAVCTL_CACHE", str(cache))
    with pytest.warns(LavctlWarning, match=f"compile cache {cache} cannot be used"):
        fun, backend = codegen.compile_function(_tiny())
    assert backend == "compiled"
    assert float(fun(3.0)) == 6.0  # exact: 2 * 3 in floating point
    assert codegen._private_cache is not None and codegen._private_cache.is_dir()


@needs_cc
def test_no_folder_to_compile_in_runs_the_virtual_machine(tmp_path, monkeypatch):
    (tmp_path / "f").write_text("")
    monkeypatch.setenv("LAVCTL_CACHE", str(tmp_path / "f" / "c"))

    def nowhere():
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), tempfile.gettempdir())

    monkeypatch.setattr(codegen, "_private_cache_dir", nowhere)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LavctlWarning)
        fun, backend = codegen.compile_function(_tiny())
    assert backend.startswith("casadi-vm (no folder to compile in")
    assert float(fun(3.0)) == 6.0


@needs_cc
def test_a_killed_compile_s_build_folder_is_swept_by_the_next(tmp_path, monkeypatch):
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(proc.stdout)
    host = fileio.temp_prefix("x").split(".lavctl-")[1].rsplit("-", 2)[0]
    stale = tmp_path / f".build.lavctl-{host}-{dead}-abcd"
    stale.mkdir()
    (stale / "lavctl_fun.c").write_bytes(b"/* tens of MB in real life */\n")
    monkeypatch.setenv("LAVCTL_CACHE", str(tmp_path))
    _, backend = codegen.compile_function(_tiny())
    assert backend == "compiled"
    assert _leftovers(tmp_path) == []
    assert [p.suffix for p in tmp_path.iterdir()] == [".so"]


@needs_cc
@pytest.mark.parametrize("damage", [b"", b"\x7fELF cut short"])
def test_a_damaged_cached_library_is_built_again_not_loaded(tmp_path, monkeypatch, damage):
    # A 0-byte library (a crash, a full disk) gave a 44-line CasADi traceback on every later run.
    monkeypatch.setenv("LAVCTL_CACHE", str(tmp_path))
    codegen.compile_function(_tiny("lavctl_damaged_cache_test"))
    (lib,) = tmp_path.glob("*.so")
    lib.write_bytes(damage)
    fun, backend = codegen.compile_function(_tiny("lavctl_damaged_cache_test"))
    assert backend == "compiled" and float(fun(5.0)) == 10.0  # exact in floating point
    assert [p.name for p in tmp_path.glob("*.so")] == [lib.name] and lib.stat().st_size > 1000


@needs_cc
def test_a_read_only_cache_still_serves_the_libraries_it_holds(tmp_path, monkeypatch):
    monkeypatch.setenv("LAVCTL_CACHE", str(tmp_path))
    _, backend = codegen.compile_function(_tiny("lavctl_read_only_cache_test"))
    assert backend == "compiled"
    held = sorted(tmp_path.glob("*.so"))
    real = tempfile.mkdtemp

    def mkdtemp(*args, dir=None, **kwargs):  # the cache turned read-only since
        if dir is not None and Path(dir) == tmp_path:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(fileio.tempfile, "mkdtemp", mkdtemp)
    with pytest.warns(LavctlWarning, match="cannot be used"):
        fun, backend = codegen.compile_function(_tiny("lavctl_read_only_cache_test"))
    assert backend == "compiled" and float(fun(4.0)) == 8.0  # exact in floating point
    assert not list(codegen._private_cache.glob(held[0].name))  # loaded from the cache, not compiled again


@needs_cc
def test_a_full_cache_disk_compiles_in_the_private_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("LAVCTL_CACHE", str(tmp_path))
    real = codegen._build

    def build(fun, flags, compiler, cache, stage):
        if cache == tmp_path:  # ENOSPC while writing the source into the cache's disk
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(stage / "lavctl_fun.c"))
        return real(fun, flags, compiler, cache, stage)

    monkeypatch.setattr(codegen, "_build", build)
    with pytest.warns(LavctlWarning, match="cannot be used \\(No space left on device\\)"):
        fun, backend = codegen.compile_function(_tiny("lavctl_full_cache_test"))
    assert backend == "compiled" and float(fun(1.5)) == 3.0  # exact in floating point
    assert list(tmp_path.iterdir()) == []  # the cache's build folder went too
