"""The runner: local pool and Dask results equal the serial run's bit for bit; resume, crashes and Ctrl-C.

The evaluator is the fake of :mod:`tests.runner_fakes` (deterministic numpy), so every comparison here is
exact: the consolidated ``results.parquet`` files are compared byte for byte, which covers the rows, their
order, the column types and the metadata at once.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lavctl import LavctlError
from lavctl.exploration import read_table
from lavctl.exploration.runner import default_group_size, run_cases
from lavctl.exploration.table import numpy_columns, open_table

from .conftest import REPO
from .runner_fakes import SPEC_HASH, SPEC_TEXT, VERSION, FakeContext, fake_evaluate, make_cases


def _open(folder, resume=False):
    return open_table(folder, spec_hash=SPEC_HASH, spec_text=SPEC_TEXT, lavctl_version=VERSION, resume=resume)


def _serial_bytes(folder: Path, cases) -> bytes:
    """The table of one in-process call over all cases: what every runner must reproduce."""
    table = _open(folder)
    table.append(fake_evaluate(FakeContext(), cases))
    data = table.consolidate().read_bytes()
    table.close()
    return data


def _logged(path: Path) -> list[str]:
    return path.read_text(encoding="ascii").split() if path.exists() else []


def test_local_pool_equals_serial_run(tmp_path):
    cases = make_cases(30)
    table = _open(tmp_path / "out")
    calls = []
    summary = run_cases(fake_evaluate, FakeContext(log=str(tmp_path / "log")), cases, table, workers=2,
                        group_size=4, progress=lambda done, total: calls.append((done, total)))
    assert summary.table_path.read_bytes() == _serial_bytes(tmp_path / "ref", cases)
    assert (summary.total, summary.done, summary.skipped, summary.retried_groups) == (30, 30, 0, 0)
    statuses = numpy_columns(read_table(summary.table_path), ["status"])["status"].tolist()
    assert summary.failed == {"envelope": statuses.count("envelope")} and statuses.count("envelope") > 0
    assert sorted(_logged(tmp_path / "log")) == sorted(c.key for c in cases)  # each case flown once
    assert calls[0] == (0, 30) and calls[-1] == (30, 30) and len(calls) == 1 + 8  # 30 cases in groups of 4


def test_resume_flies_only_the_unfinished_cases(tmp_path):
    cases = make_cases(20)
    first = _open(tmp_path / "out")
    run_cases(fake_evaluate, FakeContext(), cases[:7], first, workers=1, progress=False)
    first.close()
    again = _open(tmp_path / "out", resume=True)
    summary = run_cases(fake_evaluate, FakeContext(log=str(tmp_path / "log")), cases + cases[:3], again,
                        workers=2, progress=False)
    assert (summary.total, summary.done, summary.skipped) == (20, 13, 7)  # the repeated cases count once
    assert sorted(_logged(tmp_path / "log")) == sorted(c.key for c in cases[7:])
    assert summary.table_path.read_bytes() == _serial_bytes(tmp_path / "ref", cases)


def test_a_dead_worker_s_group_is_flown_again(tmp_path):
    cases = make_cases(16)
    context = FakeContext(die_on=(cases[5].key,), die_once_dir=str(tmp_path))  # dies the first time only
    summary = run_cases(fake_evaluate, context, cases, _open(tmp_path / "out"), workers=2, group_size=2,
                        progress=False)
    assert summary.retried_groups >= 1
    assert summary.table_path.read_bytes() == _serial_bytes(tmp_path / "ref", cases)


def test_a_group_that_always_kills_its_worker_is_recorded_as_errors(tmp_path):
    cases = make_cases(16)
    poison = cases[5]
    summary = run_cases(fake_evaluate, FakeContext(die_on=(poison.key,)), cases, _open(tmp_path / "out"),
                        workers=2, group_size=2, retries=1, progress=False)
    table = numpy_columns(read_table(summary.table_path))
    errors = {k: m for k, s, m in zip(table["key"], table["status"], table["message"]) if s == "error"}
    # Groups of 2 in order: the poison case shares its group with case 4; the other groups fly fine alone.
    assert set(errors) == {cases[4].key, poison.key}
    assert all("worker process died 2 times" in m for m in errors.values())
    assert summary.failed["error"] == 2 and summary.done == 16
    serial = {r["key"]: r for r in fake_evaluate(FakeContext(), [c for c in cases if c.key not in errors])}
    flown = [i for i, key in enumerate(table["key"]) if key not in errors]
    # Exactly the serial values (NaN where the serial run has NaN: the envelope cases).
    np.testing.assert_array_equal(table["tracking.iae_deg_s"][flown],
                                  [serial[table["key"][i]]["tracking.iae_deg_s"] for i in flown])


def test_an_evaluator_exception_stops_the_sweep_and_keeps_finished_groups(tmp_path):
    cases = make_cases(12)
    table = _open(tmp_path / "out")
    with pytest.raises(RuntimeError, match="fake evaluator bug"):
        run_cases(fake_evaluate, FakeContext(raise_on=(cases[9].key,)), cases, table, workers=1, group_size=3,
                  progress=False)
    kept = set(read_table(tmp_path / "out" / "results.parquet").column("key").to_pylist())
    assert {c.key for c in cases[:9]} == kept  # the three groups before the bad one, one worker in order


def test_default_group_size():
    assert default_group_size(1000, 2) == 16
    assert default_group_size(40, 2) == 5
    assert default_group_size(3, 8) == 1


def test_bad_workers_refused(tmp_path):
    with pytest.raises(LavctlError, match="workers: must be a whole number from 1 to "):
        run_cases(fake_evaluate, FakeContext(), make_cases(2), _open(tmp_path / "out"), workers=0, progress=False)


def test_unreachable_scheduler_is_one_line_naming_the_address(tmp_path):
    with socket.socket() as s:  # a port nobody listens on once this socket is closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    with pytest.raises(LavctlError) as err:
        run_cases(fake_evaluate, FakeContext(), make_cases(4), _open(tmp_path / "out"), scheduler=address,
                  progress=False)
    assert str(err.value).startswith(f"--scheduler {address}: cannot reach a Dask scheduler")
    assert "refused" in str(err.value)  # answered by the refusal itself, not by a timeout
    assert "\n" not in str(err.value)


def test_ctrl_c_keeps_finished_cases_and_resume_completes_the_same_table(tmp_path):
    cases = make_cases(40)
    out, log1, log2 = tmp_path / "out", tmp_path / "log1", tmp_path / "log2"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    # 0.5 s a case: 20 groups of two on two workers take 10 s, so the Ctrl-C sent after the third part
    # lands mid-run even when this process is slow to see the parts. At 0.1 s a case the whole run took
    # 2 s, and in two full-suite runs of five on a loaded machine it ended first (exit 0, not 130).
    proc = subprocess.Popen([sys.executable, "-m", "tests.runner_fakes", str(out), str(log1), "40", "0.5"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120  # a guard against a hang, not a timing assertion
        while len(list((out / "parts").glob("part-*.parquet"))) < 3 and proc.poll() is None:
            assert time.monotonic() < deadline, "the sweep wrote no parts"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err.decode()
    interrupted = set(read_table(out / "results.parquet").column("key").to_pylist())  # consolidated on Ctrl-C
    assert 6 <= len(interrupted) < 40
    assert not list((out / "parts").glob("part-*.parquet"))

    table = _open(out, resume=True)
    summary = run_cases(fake_evaluate, FakeContext(log=str(log2)), cases, table, workers=2, group_size=2,
                        progress=False)
    again = _logged(log2)
    assert not interrupted & set(again)  # no finished case flown again
    assert len(again) == len(set(again)) == 40 - len(interrupted) == summary.done
    assert set(_logged(log1)) | set(again) == {c.key for c in cases}
    assert summary.table_path.read_bytes() == _serial_bytes(tmp_path / "ref", cases)


def test_dask_sweep_survives_a_killed_worker(tmp_path):
    distributed = pytest.importorskip("distributed")
    cases = make_cases(48)
    cluster_args = dict(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None)
    with distributed.LocalCluster(**cluster_args) as cluster, distributed.Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        killed_at = []

        def kill_one(done, total):
            if done >= 8 and not killed_at:  # two groups in: the sweep is well under way
                os.kill(pids[0], signal.SIGKILL)
                killed_at.append(done)

        summary = run_cases(fake_evaluate, FakeContext(delay_s=0.05), cases, _open(tmp_path / "out"),
                            scheduler=cluster.scheduler_address, group_size=4, progress=kill_one)
    assert killed_at and killed_at[0] < 48
    assert (summary.done, summary.skipped) == (48, 0)
    table = read_table(summary.table_path)
    assert sorted(table.column("key").to_pylist()) == sorted(c.key for c in cases)  # none lost, none twice
    assert summary.table_path.read_bytes() == _serial_bytes(tmp_path / "ref", cases)
    print(f"dask: killed a worker at {killed_at[0]}/48 cases, {summary.retried_groups} groups rescheduled, "
          f"{summary.wall_time_s:.2f} s")
