"""Process plumbing of the command line, apart from the commands.

- exit statuses: :data:`EXIT_OK`, :data:`EXIT_INPUT`, and 128 + a signal's number
  (:data:`EXIT_SIGINT`, :data:`EXIT_SIGTERM`);
- signal deferral: while a command runs, SIGINT, SIGTERM and SIGHUP raise an exception
  (:func:`signals_raise`, :class:`Terminated`), deferred out of code that would swallow it
  (:data:`_SWALLOWING`);
- the stdout guard (:class:`Stdout`): a write fault becomes standard output's own error;
- the warning format (:func:`show_warning`), one line ``lavctl: warning: ...``;
- the progress bar on stderr (:class:`ProgressBar`) and the compile notice
  (:func:`announce_compiles`).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import shutil
import signal
import sys
import threading

from ..errors import LavctlWarning

__all__ = ["EXIT_OK", "EXIT_INPUT", "EXIT_SIGINT", "EXIT_SIGTERM"]

#: Exit status of a command that did its work, and of one refused (bad input) or failed (a fault).
EXIT_OK = 0
EXIT_INPUT = 1


#: Exit status of a command ended by a signal: 128 + the signal's number, as a shell reports it.
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM


class Terminated(BaseException):
    """Raised by the SIGTERM (and SIGHUP) handler, so that ``finally`` blocks and the atomic writers clean up."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: Code that swallows any exception, a signal's included, by file and function (None: any):
#: every import (libraries guard optional imports with a bare ``except:``, as python-control's
#: ``slycot_check`` does), python-control's ``StateSpace.feedback``, and CasADi's Python layer
#: (its argument conversions try numpy casts under bare excepts, and its C++ typemaps clear a
#: Python error to try the next conversion). A signal arriving there is raised once that code
#: has returned, else the command would go on as if it had never come.
#: So do weakref callbacks and ``__del__`` methods: Python prints an exception raised there as
#: "Exception ignored", with a traceback, and goes on.
_SWALLOWING = (("control/statesp.py", "feedback"), ("casadi/casadi.py", None), ("/weakref.py", None), ("", "__del__"))
#: How often a deferred signal looks again whether it can be raised, s: CasADi calls fill most of
#: a flight, so the retries are frequent enough to land between them.
_RETRY_S = 0.005
_pending: list[int] = []


def _in_swallowing_code(frame) -> bool:
    while frame is not None:
        code = frame.f_code
        path = code.co_filename.replace(os.sep, "/")
        if path.startswith("<frozen importlib") or any(
                path.endswith(tail) and name in (None, code.co_name) for tail, name in _SWALLOWING):
            return True
        frame = frame.f_back
    return False


def _signal_exception(signum: int) -> BaseException:
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)


def _raise_signal(signum: int, frame) -> None:
    """Raise the exception a signal ends a command with, or defer it out of code that would swallow it.

    Either way no output is committed from now on (:func:`lavctl.fileio.cancel_commits`): if the
    exception is swallowed after all, it resurfaces at the command's next commit.
    """
    from .. import fileio

    fileio.cancel_commits(_signal_exception(signum))
    if _in_swallowing_code(frame):
        if signum not in _pending:
            _pending.append(signum)
        signal.setitimer(signal.ITIMER_REAL, _RETRY_S)
        return
    _pending.clear()
    raise _signal_exception(signum)


def _retry_pending(signum, frame) -> None:
    if _pending:
        _raise_signal(_pending[0], frame)


@contextlib.contextmanager
def signals_raise():
    """While a command runs: SIGINT, SIGTERM and SIGHUP raise, so ``finally`` blocks and the atomic writers
    clean up; none is lost in code that swallows exceptions (see :data:`_SWALLOWING`)."""
    if threading.current_thread() is not threading.main_thread():  # handlers can be set from the main thread only
        yield
        return
    wanted = [signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)]
    handlers = {n: signal.signal(n, _raise_signal) for n in wanted if n is not None}
    handlers[signal.SIGALRM] = signal.signal(signal.SIGALRM, _retry_pending)
    from .. import fileio

    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        _pending.clear()
        fileio.cancel_commits(None)
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


class Stdout:
    """sys.stdout, with a write fault (closed pipe, full disk) named as standard output's."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        if self._stream is None:  # started with stdout closed (``lavctl params >&-``)
            raise StdoutError(OSError(errno.EBADF, "closed"))
        try:
            return self._stream.write(text)
        except OSError as exc:
            raise StdoutError(exc) from None

    def flush(self):
        if self._stream is None:
            return
        try:
            self._stream.flush()
        except OSError as exc:
            raise StdoutError(exc) from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


class StdoutError(Exception):
    def __init__(self, exc: OSError):
        super().__init__(exc)
        self.exc = exc


def silence_stdout() -> None:
    """Point the real stdout at /dev/null, so the interpreter's final flush of what is left fails no more."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.__stdout__.fileno())
        os.close(fd)
    except (OSError, AttributeError, ValueError):
        pass


def show_warning(message, category, filename, lineno, file=None, line=None):
    """Every warning as one line, ``lavctl: warning: ...``.

    lavctl's own say what and where in their message. A library's (NumPy, matplotlib,
    python-control) keep their category and the file and line that raised it, in brackets,
    but not Python's two-line form with the source line, which reads as a crash.
    """
    text = " ".join(str(message).split())
    if not issubclass(category, LavctlWarning):
        text += f" [{category.__name__}, {os.path.basename(filename)}:{lineno}]"
    print(f"lavctl: warning: {text}", file=sys.stderr)


def os_error_text(exc: OSError) -> str:
    what = exc.strerror or str(exc)
    return f"{exc.filename}: {what}" if exc.filename else what


class ProgressBar:
    """Progress on stderr: a one-line bar with the stage's name on a terminal, else one line per stage.

    Called as ``bar(fraction)`` or ``bar(fraction, stage)``. Without a terminal (a log, a pipe) only named
    stages are printed, once each ("report: flying Table 4 patterns (3/8)"): a bar's carriage returns
    would fill a log with one line per update.
    """

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled = label, enabled
        self.stage = None

    def __call__(self, fraction: float, stage: str | None = None) -> None:
        if not self.enabled:
            return
        if not sys.stderr.isatty():
            if stage is not None and stage != self.stage and stage != "done":
                sys.stderr.write(f"{self.label}: {stage}\n")
                sys.stderr.flush()
            self.stage = stage if stage is not None else self.stage
            return
        self.stage = stage if stage is not None else self.stage
        filled = int(30 * fraction)
        name = f" {self.stage}" if self.stage and self.stage != "done" else ""
        width = shutil.get_terminal_size((80, 24)).columns
        line = f"{self.label} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%{name}"[:width - 1]
        sys.stderr.write(f"\r{line}\x1b[K")  # clear what a longer stage name left
        if fraction >= 1:
            sys.stderr.write("\n")
        sys.stderr.flush()


class _CompileNotice(logging.Handler):
    """Shows the library's "compiling ..." records (:data:`lavctl.codegen.COMPILE_LOG`) as one stderr line."""

    def emit(self, record) -> None:
        sys.stderr.write(f"lavctl: {record.getMessage()}\n")
        sys.stderr.flush()


def announce_compiles() -> None:
    """Before a command that may compile: say when a compile is about to happen (once per process)."""
    log = logging.getLogger("lavctl.compile")
    if not any(isinstance(h, _CompileNotice) for h in log.handlers):
        log.addHandler(_CompileNotice())
        log.setLevel(logging.INFO)
        log.propagate = False
