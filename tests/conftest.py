"""Helpers shared by the test modules."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable

from wmrf_env.robots.atsmc import ATSMCConfig

#: ATSMC settings that exercise every option (the compiled and numpy paths are compared on them)
ATSMC_OPTIONS = [
    ATSMCConfig(),
    ATSMCConfig(boundary_layer=0.05, u_max=(15.0, 15.0), anti_windup="conditional"),
    ATSMCConfig(u_max=(15.0, 15.0), anti_windup="projection", F_hat_max=(5.0, 5.0)),
    ATSMCConfig(adaptation=False, dt=1e-2),
]


def kill_when(
    cmd: list[str], ready: Callable[[], bool], timeout: float, settle: float = 0.0
) -> None:
    """Start ``cmd``, SIGKILL it once ``ready()`` holds (or after ``timeout`` s), reap it.

    ``settle`` s pass between ``ready()`` and the kill.
    """
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + timeout
        while time.time() < deadline and not ready():
            time.sleep(0.05)
        time.sleep(settle)
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()


# The hostile-input classes of docs/reliability.md; ``@pytest.mark.reliability("files")``
# files a test under one, and ``pytest --collect-only -q --reliability-table`` prints how
# many collected cases each class holds (the counts the docs' table quotes).
RELIABILITY_CLASSES = {
    "episode-length": "Episode lengths",
    "types": "Wrong types",
    "physics": "Values the physics cannot honour",
    "actions": "Actions (AEC, parallel, batched)",
    "solver": "Solver diagnostics",
    "files": "Damaged or foreign files",
    "resume": "Resume with other settings",
    "cli": "Bad CLI values and paths",
    "overwrite": "Silent overwrites",
    "faults": "Killed runs (SIGKILL) and resume",
}


def pytest_addoption(parser):
    parser.addoption(
        "--reliability-table",
        action="store_true",
        help="after collection, print the number of cases per reliability class",
    )


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "reliability(cls): a regression test of one hostile-input class"
    )


def pytest_collection_finish(session):
    if not session.config.getoption("--reliability-table"):
        return
    counts = dict.fromkeys(RELIABILITY_CLASSES, 0)
    for item in session.items:
        for mark in item.iter_markers("reliability"):
            (cls,) = mark.args
            if cls not in counts:
                raise ValueError(f"reliability class {cls!r} is not one of {list(counts)}")
            counts[cls] += 1
    lines = ["", "| class | cases |", "|---|---|"]
    lines += [f"| {RELIABILITY_CLASSES[k]} | {n} |" for k, n in counts.items()]
    lines.append(f"| total | {sum(counts.values())} |")
    print("\n".join(lines))
