"""How many cores this process may use for the threads of its own work.

A stage that runs parts of its work on threads of its own (the model's tiles, hashing
two files at once) asks :func:`cores` how many it may keep busy. By default that is the
cores the operating system lets the process run on (its affinity: ``taskset`` and
cgroup CPU sets narrow it). ``AAMR_CORES`` narrows it further: `aamr batch` gives each
of its local workers its share of the machine that way (two workers on two cores: one
core each), so that two workers' threads do not contend for the same cores.
"""

from __future__ import annotations

import os

from .errors import ConfigError

ENV = "AAMR_CORES"


def available() -> int:
    """The cores the operating system lets this process run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def cores() -> int:
    """The cores this process may keep busy: :func:`available`, or ``AAMR_CORES`` when
    it is set and smaller. A value that is no positive whole number is refused
    (ConfigError), not ignored."""
    n = available()
    value = os.environ.get(ENV, "").strip()
    if not value:
        return n
    if not (value.isascii() and value.isdigit()) or int(value) < 1:
        raise ConfigError(
            f"{ENV}={os.environ[ENV]!r}: not a number of cores (a whole number, 1 or more)"
        )
    return min(n, int(value))


def share(workers: int) -> int:
    """Each of ``workers`` processes' share of this machine's cores (at least one)."""
    return max(1, available() // max(1, workers))
