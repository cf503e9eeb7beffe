"""Run a sweep's cases into its results table: on local processes, or on a Dask cluster.

Cases go out in groups (a few seconds of flights each); each finished group is appended to the table as its
own part at once, so an interruption loses at most the groups in flight. Cases already in the table are
skipped, which is how a sweep resumes.

Locally the groups run on a process pool (``forkserver``: CasADi and its threads do not survive ``fork``), one
group per worker at a time; the fork server imports lavctl once (:data:`WORKER_PRELOAD`), so a worker starts
in milliseconds, not the 2 s an import of its own took. A worker that dies (a crash in compiled code, the
out-of-memory killer) breaks the pool: the groups that were in flight are flown again on a new pool, each
alone, so the group that kills its worker is told from the ones that only shared the pool with it; a group
whose worker died more than ``retries`` times is recorded as ``"error"`` rows. On a Dask cluster the scheduler
reschedules the tasks of a dead worker itself, and gives up on a task whose workers died
``distributed.scheduler.allowed-failures`` times (then its cases are recorded as ``"error"``).

An exception the evaluator raises (rather than a row with status ``"error"``, which is how it reports a case
that failed) is a bug: the sweep stops, keeping the finished groups, and the exception propagates.
"""

from __future__ import annotations

import asyncio
import hashlib
import math
import multiprocessing
import os
import signal
import socket
import sys
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..bounds import check_workers
from ..errors import LavctlError
from .cases import METRICS, Case, no_responses
from .table import ResultsTable

__all__ = ["kill_pool", "MAX_GROUP", "GROUPS_PER_WORKER", "CONNECT_TIMEOUT_S", "RunSummary", "error_row",
    "default_group_size", "run_cases", "connect", "check_scheduler"]

#: Largest default group: a few seconds of ten-second flights on one core.
MAX_GROUP = 16
#: Groups per worker the default group size aims at, so that the last groups do not leave cores idle long.
GROUPS_PER_WORKER = 4
#: How long to wait for a Dask scheduler before giving up, s (the issue asks for an error within 10 s).
CONNECT_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class RunSummary:
    """What :func:`run_cases` did.

    Attributes
    ----------
    total : int
        Distinct cases asked for (equal cases, by key, count once).
    done : int
        Cases whose rows this run wrote.
    skipped : int
        Cases already in the table (a resumed sweep), not flown again.
    failed : dict of str to int
        Rows of this run whose status is not ``"ok"``, by status.
    retried_groups : int
        Group runs repeated because a worker died (local: resubmissions; Dask: tasks the scheduler
        rescheduled after a worker loss, as it counted them).
    wall_time_s : float
    table_path : pathlib.Path
        The consolidated table (``results.parquet``).
    """

    total: int
    done: int
    skipped: int
    failed: dict[str, int] = field(default_factory=dict)
    retried_groups: int = 0
    wall_time_s: float = 0.0
    table_path: Path | None = None


def error_row(case: Case, message: str) -> dict:
    """The row of a case that could not be flown: status ``"error"``, the message, every metric and response NaN."""
    row = {"key": case.key, "sample": int(case.sample), "flight": case.flight.name, "gain_set": case.gain_set}
    row.update({name: float(v) for name, v in case.values})
    row.update({"status": "error", "message": " ".join(message.split())})
    row.update({m: math.nan for m in METRICS})
    row.update(no_responses())
    return row


def default_group_size(pending: int, workers: int) -> int:
    """Cases per group: at most :data:`MAX_GROUP`, fewer so each worker gets about :data:`GROUPS_PER_WORKER`."""
    return max(1, min(MAX_GROUP, math.ceil(pending / (GROUPS_PER_WORKER * max(1, workers)))))


def _group_id(cases: list[Case]) -> str:
    return hashlib.sha256("\n".join(c.key for c in cases).encode()).hexdigest()[:16]


class _Progress:
    """A tqdm bar on stderr (when it is a terminal), a callable, or nothing."""

    def __init__(self, progress, total: int, initial: int):
        self.done = initial
        self.total = total
        self._call = progress if callable(progress) else None
        self._bar = None
        if progress is True and sys.stderr is not None and sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit="case", file=sys.stderr, dynamic_ncols=True,
                             desc="sweep", smoothing=0.1)
        if self._call is not None:
            self._call(self.done, self.total)

    def advance(self, n: int) -> None:
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
        if self._call is not None:
            self._call(self.done, self.total)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class _Recorder:
    """Appends finished groups to the table, once each, and keeps the counts."""

    def __init__(self, table: ResultsTable, progress: _Progress):
        self.table = table
        self.progress = progress
        self.written: set[str] = set()
        self.done = 0
        self.failed: dict[str, int] = {}

    def record(self, gid: str, rows: list[dict]) -> None:
        if gid in self.written:  # a group computed twice (a rescheduled Dask task) is written once
            return
        self.table.append(rows)
        self.written.add(gid)
        self.done += len(rows)
        for row in rows:
            if row["status"] != "ok":
                self.failed[row["status"]] = self.failed.get(row["status"], 0) + 1
        self.progress.advance(len(rows))


def run_cases(evaluate: Callable[[object, list[Case]], list[dict]], context, cases, table: ResultsTable, *,
              workers: int | None = None, scheduler: str | None = None, group_size: int | None = None,
              retries: int = 2, progress: bool | Callable[[int, int], None] = True) -> RunSummary:
    """Fly the cases not yet in ``table`` and append their rows to it; consolidate the table at the end.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(context, cases) -> list of row dicts``, a module-level function (it is sent to other
        processes by reference), e.g. :func:`lavctl.exploration.batch.evaluate_cases`.
    context : picklable
        Passed to every call (e.g. a ``SweepContext``).
    cases : iterable of Case
    table : ResultsTable
        From :func:`lavctl.exploration.table.open_table`.
    workers : int, optional
        Local worker processes (default ``os.cpu_count()``); ignored with ``scheduler``.
    scheduler : str, optional
        A Dask scheduler's address (``tcp://host:8786``): run there instead of locally.
    group_size : int, optional
        Cases per group (default :func:`default_group_size`).
    retries : int
        Local: how many times a group whose worker died is flown again before its cases are recorded as
        errors. Dask: the tasks' ``retries`` (for exceptions; worker deaths are the scheduler's to count).
    progress : bool or callable
        True: a bar on stderr when it is a terminal; a callable gets ``(done, total)`` cases after each group
        (done includes the skipped ones); False: nothing.

    Returns
    -------
    RunSummary

    Raises
    ------
    LavctlError
        The scheduler cannot be reached (one line naming the address), bad ``workers``/``group_size``.
    KeyboardInterrupt
        Re-raised after the pool is shut down without waiting and the finished groups are consolidated; so
        is any other exception (the evaluator's, a signal's).
    """
    start = time.perf_counter()
    unique: dict[str, Case] = {}
    for case in cases:
        unique.setdefault(case.key, case)
    finished = table.finished_keys()
    pending = [c for k, c in unique.items() if k not in finished]
    skipped = len(unique) - len(pending)
    check_workers(workers)  # the range `--workers` takes: no more than a few per core
    if group_size is not None and (isinstance(group_size, bool) or not isinstance(group_size, int)
                                   or group_size < 1):
        raise LavctlError(f"group size {group_size!r}: must be a positive integer")
    if not isinstance(retries, int) or retries < 0:
        raise LavctlError(f"retries {retries!r}: must be a non-negative integer")

    bar = _Progress(progress, len(unique), skipped)
    recorder = _Recorder(table, bar)
    retried = 0
    try:
        if pending:
            if scheduler is not None:
                retried = _run_dask(evaluate, context, pending, scheduler, group_size, retries, recorder)
            else:
                n = workers or os.cpu_count() or 1
                groups = _groups(pending, group_size or default_group_size(len(pending), n))
                retried = _run_local(evaluate, context, groups, n, retries, recorder)
    except BaseException:
        bar.close()
        try:
            table.consolidate()
        except Exception:  # the interruption or failure is the news; the parts stay for the next run
            pass
        raise
    bar.close()
    path = table.consolidate()
    return RunSummary(total=len(unique), done=recorder.done, skipped=skipped, failed=dict(recorder.failed),
                      retried_groups=retried, wall_time_s=time.perf_counter() - start, table_path=path)


def _groups(cases: list[Case], size: int) -> list[tuple[str, list[Case]]]:
    chunks = [cases[i:i + size] for i in range(0, len(cases), size)]
    return [(_group_id(chunk), chunk) for chunk in chunks]


# --- local processes ---------------------------------------------------------------------------------

def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the parent decides what happens, a worker must not report
    # the interrupt as its group's failure.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: What the fork server imports once, before it forks any worker: the case evaluator and the closed loop
#: (numpy, CasADi), which each worker would otherwise import for itself (about 2 s a worker). Nothing is
#: evaluated there, so no CasADi thread exists when a worker is forked; OpenBLAS's idle pool is stopped and
#: restarted across the fork by its own fork handlers.
WORKER_PRELOAD = ("lavctl.exploration.batch", "lavctl.closed_loop")


def new_pool(workers: int) -> ProcessPoolExecutor:
    context = multiprocessing.get_context("forkserver")
    # Takes effect when the fork server starts (once per process); an import that fails there is skipped,
    # and the worker then imports for itself.
    context.set_forkserver_preload(list(WORKER_PRELOAD))
    return ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init)


def kill_pool(pool: ProcessPoolExecutor) -> None:
    """Shut the pool down without waiting for the groups in flight (their workers are killed)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # Python < 3.14 has no public way
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        try:
            proc.kill()
        except (OSError, ValueError, AttributeError):
            pass
    for proc in processes:
        try:
            proc.join(timeout=2.0)
        except (OSError, ValueError, AssertionError, AttributeError):
            pass


def _check_workers_start() -> None:
    """Refuse to blame a group for workers that die before running anything (an unimportable main module,
    an initializer or an environment that kills every process): its cases would be recorded as errors."""
    pool = new_pool(1)
    try:
        pool.submit(os.getpid).result()
    except BrokenProcessPool:
        raise LavctlError("local worker processes die before running anything (see the messages above); "
                          "no case is recorded as failed") from None
    finally:
        kill_pool(pool)


def _run_local(evaluate, context, groups, workers: int, retries: int, recorder: _Recorder) -> int:
    """Run the groups on a process pool, renewing it when a worker dies; returns the groups retried."""
    queue = deque(groups)
    suspects: deque = deque()  # groups in flight when a worker died: flown again one at a time
    deaths: dict[str, int] = {}
    retried = 0
    while queue or suspects:
        pool = new_pool(workers)
        inflight: dict = {}
        broken = False
        try:
            while (queue or suspects or inflight) and not broken:
                try:
                    if suspects:
                        if not inflight:
                            fut = pool.submit(evaluate, context, suspects[0][1])
                            inflight[fut] = suspects.popleft()  # taken off only once submitted
                    else:
                        while queue and len(inflight) < workers:
                            fut = pool.submit(evaluate, context, queue[0][1])
                            inflight[fut] = queue.popleft()
                except BrokenProcessPool:
                    # A worker died between the wait and this submit: the group never ran, so it stays
                    # where it was (no death counted); the ones in flight are judged below.
                    broken = True
                    if not inflight:
                        break
                done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                for fut in done:
                    if isinstance(fut.exception(), BrokenProcessPool):
                        broken = True
                        continue
                    gid, chunk = inflight.pop(fut)
                    recorder.record(gid, fut.result())  # an evaluator's exception propagates here
            if broken:
                wait(list(inflight))  # the pool fails every future it had; let it finish doing so
                for fut, (gid, chunk) in list(inflight.items()):
                    if fut.exception() is None:
                        recorder.record(gid, fut.result())
                        continue
                    if not isinstance(fut.exception(), BrokenProcessPool):
                        fut.result()
                    deaths[gid] = deaths.get(gid, 0) + 1
                    if deaths[gid] > retries:
                        _check_workers_start()
                        message = (f"worker process died {deaths[gid]} times flying this case's group "
                                   f"({' '.join(str(fut.exception()).split())})")
                        recorder.record(gid, [error_row(c, message) for c in chunk])
                    else:
                        suspects.append((gid, chunk))
                        retried += 1
                inflight.clear()
        except BaseException:
            kill_pool(pool)
            raise
        if broken:
            kill_pool(pool)
        else:
            pool.shutdown(wait=True)
    return retried


# --- Dask ----------------------------------------------------------------------------------------------

def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``address``, or a one-line error naming it.

    Raises
    ------
    LavctlError
        ``--scheduler ADDRESS: cannot reach a Dask scheduler (...)`` within about ``timeout_s``.
    """
    check_scheduler(address, timeout_s)
    from distributed import Client

    try:
        return Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise LavctlError(f"--scheduler {address}: cannot reach a Dask scheduler ({reason})") from None


def check_scheduler(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse, in one line naming ``address``, a Dask scheduler that cannot be reached within ``timeout_s``.

    Raises
    ------
    LavctlError
        As :func:`connect`.
    """
    try:
        import distributed  # noqa: F401
    except ImportError as exc:
        raise LavctlError(f"--scheduler {address}: dask.distributed is not installed ({exc})") from None
    try:
        # A Client that failed to connect still tries to close itself when collected, and waits 10 s for
        # it at exit: so reach the scheduler with a bare connection first.
        asyncio.run(_reach(address, timeout_s))
    except (OSError, ValueError, TypeError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise LavctlError(f"--scheduler {address}: cannot reach a Dask scheduler ({reason})") from None
    except Exception as exc:  # something answered, but not Dask's protocol (its framing reads garbage lengths)
        reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:120]
        raise LavctlError(f"--scheduler {address}: what answers there is not a Dask scheduler ({reason})") from None


async def _reach(address: str, timeout_s: float) -> None:
    from distributed.comm import connect as comm_connect
    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, location = parse_address(address)
    if scheme == "tcp":
        # Dask retries a refused connection until its timeout (a scheduler may be starting); a plain
        # socket first makes "nothing listens there" (a typo'd port, a stopped scheduler) an answer at
        # once, not after timeout_s. Whatever does listen still has to speak Dask's protocol below.
        host, port = parse_host_port(location)
        socket.create_connection((host, port), timeout=timeout_s).close()
    comm = await comm_connect(address, timeout=timeout_s)
    await comm.close()


def _rescheduled(dask_scheduler, keys) -> int:
    # Runs on the scheduler: tasks that were processing on a worker when it died are "suspicious".
    return sum(1 for k in keys if k in dask_scheduler.tasks and dask_scheduler.tasks[k].suspicious > 0)


def _run_dask(evaluate, context, pending, address: str, group_size, retries: int, recorder: _Recorder) -> int:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    client = connect(address)
    futures = []
    try:
        threads = sum(client.nthreads().values()) or 1
        groups = _groups(pending, group_size or default_group_size(len(pending), threads))
        by_key = {}
        for gid, chunk in groups:
            # The key is the group's content: the same group submitted again is the same task.
            # The context is in the key: two sweeps on one scheduler with equal cases of other vehicles
            # (model, allocation, gains behind a label) must not share results.
            where = getattr(context, "key", None) or hashlib.sha256(repr(context).encode()).hexdigest()[:16]
            fut = client.submit(evaluate, context, chunk, key=f"lavctl-flights-{where}-{gid}", retries=retries)
            futures.append(fut)
            by_key[fut.key] = (gid, chunk)
        # The client is not the default one (set_as_default=False): as_completed must be told its loop.
        for fut in as_completed(futures, loop=client.loop):
            gid, chunk = by_key[fut.key]
            try:
                rows = fut.result()
            except KilledWorker as exc:
                message = f"Dask workers died flying this case's group ({' '.join(str(exc).split())})"
                rows = [error_row(c, message) for c in chunk]
            recorder.record(gid, rows)
        try:
            return int(client.run_on_scheduler(_rescheduled, keys=[f.key for f in futures]))
        except Exception:  # a count for the summary only
            return 0
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    finally:
        futures.clear()
        client.close(timeout=CONNECT_TIMEOUT_S)
