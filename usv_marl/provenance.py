"""Where a result comes from: the commit, whether the code had uncommitted changes, the CPU.

Training summaries, checkpoint cards and the study reports record these beside their numbers,
so a figure can be traced to the code and the machine that made it.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], capture_output=True, text=True, cwd=REPO_ROOT)
    except OSError:  # no git on this machine
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def git_commit(short: bool = False) -> str:
    """The checked-out commit (``unknown`` outside a git checkout)."""
    return _git("rev-parse", *(["--short"] if short else []), "HEAD") or "unknown"


def git_dirty(paths: tuple[str, ...] = ("usv_marl", "conf")) -> bool:
    """Whether ``paths`` have uncommitted changes (False outside a git checkout)."""
    return bool(_git("status", "--porcelain", *paths))


@functools.cache
def cpu_model() -> str:
    """The CPU's model name as ``lscpu`` gives it (``unknown CPU`` where it cannot)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    except OSError:
        return "unknown CPU"
    for ln in out.splitlines():
        if ln.startswith("Model name"):
            return ln.split(":", 1)[1].strip()
    return "unknown CPU"
