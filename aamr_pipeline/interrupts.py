"""SIGTERM and Ctrl-C end a command where it is, and nothing is left half-written.

:func:`install` makes SIGTERM raise :class:`Terminated` and SIGINT ``KeyboardInterrupt``
wherever the process is, so the temporary outputs are removed and a run's replaced
stages put back as for any failure. A library that catches every exception (trimesh
keeps a failed optional import as an object and goes on) can swallow that exception: the
signal is remembered, and :func:`honour` raises it again at the next point where an
output would be committed (every atomic rename, the end of ``aamr run``'s transaction),
so a swallowed signal never lets a stage land.

Python code called back from C (a ctypes callback: numba's compiler, through llvmlite,
calls one while it caches a kernel) cannot raise: Python prints the exception as
"ignored" and goes on. :func:`install` keeps that quiet for the two signals' exceptions
and raises them again a few milliseconds later, outside the callback.
"""

from __future__ import annotations

import signal
import sys

_PENDING: list[int] = []


class Terminated(BaseException):
    """SIGTERM, raised where the process is (a BaseException, as KeyboardInterrupt)."""


def _raise(signum: int) -> None:
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


def _on_signal(signum, frame) -> None:
    _PENDING.append(signum)
    _raise(signum)


RETRY_S = 0.01  # how soon a signal swallowed by a callback from C is raised again


def _on_alarm(signum, frame) -> None:
    honour()


def _unraisable(info) -> None:
    """sys.unraisablehook: our own exceptions, raised where Python could not propagate
    them, are raised again shortly; anything else goes to the default hook."""
    if isinstance(info.exc_value, (Terminated, KeyboardInterrupt)) and _PENDING:
        if hasattr(signal, "setitimer"):
            signal.signal(signal.SIGALRM, _on_alarm)
            signal.setitimer(signal.ITIMER_REAL, RETRY_S)
        return  # else honour() raises it before the next output is committed
    sys.__unraisablehook__(info)


def install() -> None:
    """Handle SIGTERM and SIGINT as above (from the main thread)."""
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    sys.unraisablehook = _unraisable


def pending() -> int | None:
    """The first signal received, or None."""
    return _PENDING[0] if _PENDING else None


def honour() -> None:
    """Raise the signal received, if any: called before an output is committed."""
    if _PENDING:
        _raise(_PENDING[0])


def forget() -> None:
    """Forget the signals received: the command took Ctrl-C as its normal end (a viewer
    served until the user stops it), not as an interruption."""
    _PENDING.clear()
