"""The process's peak memory."""

from __future__ import annotations


def peak_rss_mb() -> float:
    """This process's peak resident set (MB): the kernel's high-water mark of its own
    memory (VmHWM). getrusage's ru_maxrss is not that in a process started from a
    larger one: Linux carries the parent's resident set over through fork and exec, so
    a child of a 600 MB process reports at least 600 MB. Elsewhere, ru_maxrss."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource
    import sys

    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / (1024.0 * 1024.0) if sys.platform == "darwin" else kb / 1024.0


_PAGE = None


def rss_mb() -> float:
    """This process's resident set now (MB; /proc/self/statm, about 10 µs), NaN where
    the system has no /proc."""
    global _PAGE
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            resident = int(f.read().split()[1])
    except OSError:
        return float("nan")
    if _PAGE is None:
        import os

        _PAGE = os.sysconf("SC_PAGE_SIZE")
    return resident * _PAGE / (1024.0 * 1024.0)
