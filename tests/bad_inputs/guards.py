"""Limits for running code on hostile input inside the test process: a time limit (SIGALRM)
and an address-space ceiling, so that a reader that hangs or tries to allocate tens of GB
fails its test instead of stalling the run or getting the whole pytest process killed."""
from __future__ import annotations

import contextlib
import resource
import signal
from typing import Iterator


class TimeLimit(BaseException):
    """Raised when the time is up; a BaseException, so that no ``except Exception`` in the
    code under test swallows it."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    def alarm(signum, frame):
        raise TimeLimit(f"over {seconds:g} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _vm_size() -> int:
    """This process's current address-space size in bytes (0 where /proc is missing)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


@contextlib.contextmanager
def memory_ceiling(extra_gib: float = 6.0) -> Iterator[None]:
    """Lower the soft RLIMIT_AS to the current size + ``extra_gib`` (a MemoryError beyond it),
    restoring the old limit afterwards."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    want = _vm_size() + int(extra_gib * 2 ** 30)
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    if soft != resource.RLIM_INFINITY:
        want = min(want, soft)
    resource.setrlimit(resource.RLIMIT_AS, (want, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
