"""``torch.compile`` for the package: a persistent compile cache and a fall-back to eager.

Every compiled function of usv_marl (the envs' whole step, the core's closed loop, the
learner's update) is a ``Compiled``:

- **A persistent cache.** Inductor keeps the kernels it built in ``TORCHINDUCTOR_CACHE_DIR``,
  by default a folder under the temporary directory that a reboot or a cluster node's
  clean-up wipes. Unless the user has set that variable, usv_marl points it at
  ``$XDG_CACHE_HOME/usv_marl/torchinductor`` (``~/.cache/...``), so a second process, or a
  second day, starts from the kernels already built (``python -m usv_marl.bench --only
  startup`` measures the first step cold and warm).
- **A fall-back.** A compile that fails (no C++ compiler, an unsupported platform or torch
  build) runs the function eagerly instead, with one warning line that names the setting
  which asked for the compile, never a traceback. The compiled functions are pure, so the
  failed call is simply run again eagerly; an error the eager function raises as well is the
  caller's own and propagates unchanged.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

import torch

log = logging.getLogger("usv_marl")


def cache_dir() -> Path:
    """The folder usv_marl gives Inductor's cache when ``TORCHINDUCTOR_CACHE_DIR`` is unset."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "usv_marl" / "torchinductor"


def use_persistent_cache() -> str:
    """Point Inductor's cache at ``cache_dir()`` unless the user chose one; returns the folder."""
    if "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(cache_dir())
    return os.environ["TORCHINDUCTOR_CACHE_DIR"]


class Compiled:
    """``fn`` under ``torch.compile(fn, **options)``, falling back to ``fn`` itself for good
    (with one warning line naming ``setting``) the first time compiling or running the
    compiled graph fails where the eager function does not."""

    def __init__(self, fn: Callable, setting: str, **options) -> None:
        use_persistent_cache()
        self.eager = fn
        self.setting = setting
        self.fell_back = False
        self._fn = torch.compile(fn, **options)

    def __call__(self, *args, **kwargs):
        if self.fell_back:
            return self.eager(*args, **kwargs)
        try:
            return self._fn(*args, **kwargs)
        except Exception as err:
            out = self.eager(*args, **kwargs)  # raises the caller's own errors unchanged
            self.fell_back = True
            first = (str(err).strip().splitlines() or [type(err).__name__])[0][:160]
            log.warning(
                "%s=true: torch.compile failed (%s: %s); running eager instead "
                "(set %s=false to skip the attempt)",
                self.setting,
                type(err).__name__,
                first,
                self.setting,
            )
            return out
