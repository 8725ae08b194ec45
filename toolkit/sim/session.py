"""One headless BlueSky per process: started once, reset between episodes.

BlueSky is a process-global singleton, so a process (a CLI run, a test session, each
worker of the dataset builder's pool) starts it once and resets it per episode. Its
workdir (settings.cfg, the 16 MB nav cache, output/) lives in the user cache --
$TOOLKIT_CACHE/bluesky, else $XDG_CACHE_HOME/toolkit/bluesky, else ~/.cache/toolkit/bluesky
-- never in the current directory or the repo. The first start builds the nav cache
(~8 s) under a file lock, so workers starting together neither race nor rebuild it.
BlueSky runs with its plugins off (the stock config enables AREA and DATAFEED, whose
socket thread a headless simulation has no use for).
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import os
from importlib import resources
from pathlib import Path

_started = False


def workdir() -> Path:
    base = os.environ.get("TOOLKIT_CACHE") or \
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "toolkit"
    return Path(base).expanduser().resolve() / "bluesky"


@contextlib.contextmanager
def _quiet():
    """BlueSky prints its start-up and every nav-cache read; keep stdout for our output."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def start() -> None:
    """Initialise BlueSky in this process (idempotent)."""
    global _started
    if _started:
        return
    wd = workdir()
    wd.mkdir(parents=True, exist_ok=True)
    with open(wd / "init.lock", "w") as lock, _quiet():
        fcntl.flock(lock, fcntl.LOCK_EX)
        import bluesky as bs
        config = wd / "toolkit.cfg"
        stock = (resources.files("bluesky.resources") / "default.cfg").read_text()
        config.write_text(stock + "\n# toolkit.sim.session: no plugins\nenabled_plugins = []\n")
        bs.init(mode="sim", detached=True, workdir=str(wd), configfile=str(config))
        # Only now: bluesky.tools.geo picks its compiled functions at init.
        from toolkit.sim import perf
        perf.install()
    _started = True


def command(line: str) -> None:
    """Run one stack command now, raising on failure (the detached stack would drop the error)."""
    from bluesky.stack import argparser
    from bluesky.stack.cmdparser import Command

    name, args = argparser.getnextarg(line)
    cmd = Command.cmddict.get(name.upper())
    if cmd is None:
        raise RuntimeError(f"BlueSky has no command {name!r}")
    ok, msg = cmd(args)
    if not ok:
        raise RuntimeError(f"BlueSky rejected {line!r}: {msg}")


def setup_commands(dt_s: float) -> list[str]:
    """The commands every episode starts with (also the head of a replay .scn)."""
    # CASMACHTHR 0: speeds between 0.1 and 2 m/s are otherwise read as Mach numbers.
    return [f"DT {dt_s:g}", "CASMACHTHR 0"]


def reset(dt_s: float) -> None:
    """Clear traffic, time and user waypoints; reset() puts DT back to 0.05 s, so re-issue it.

    The clock is started explicitly: BlueSky leaves INIT only once traffic exists, and
    an episode whose first spawn is later would otherwise step a frozen clock."""
    start()
    import bluesky as bs
    with _quiet():
        bs.sim.reset()
    bs.sim.op()
    for line in setup_commands(dt_s):
        command(line)
