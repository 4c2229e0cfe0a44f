"""What the command-line programs (``usv_marl.evaluate``, ``usv_marl.train``) do when a run
cannot give a meaningful result: one line on stderr and a non-zero exit, never a traceback
and never a metrics file with NaN in it.

- A bad setting (``ConfigError``, ``CheckpointError``) exits with status 2.
- A run that blew up (``NonFiniteStateError`` from the core, ``NonFiniteResult`` from a
  metric) exits with status 3.
- Inside a Hydra multirun the job instead writes its line to ``failed.json`` in its own
  folder and returns NaN, so the other jobs go on; ``FailedJobs`` (a Hydra callback, set in
  ``conf/hydra/callbacks``) prints how many jobs failed at the end of the sweep and exits 1,
  and ``usv_marl.report`` lists those jobs as failed instead of averaging them.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback

from usv_marl.agents.checkpoint import CheckpointError
from usv_marl.config import ConfigError
from usv_marl.core import NonFiniteStateError
from usv_marl.report import FAILED_FILE

EXIT_BAD_SETTING = 2
EXIT_NON_FINITE = 3


class NonFiniteResult(ArithmeticError):
    """A metric that came out NaN or infinite (the message names it)."""


def check_finite_metrics(metrics: Mapping[str, Any], prefix: str = "") -> None:
    """Raise ``NonFiniteResult`` for the first NaN or infinite number among ``metrics``
    (nested dicts and lists included); None (JSON null: not defined for this run) is fine."""
    for k, v in metrics.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            check_finite_metrics(v, key + ".")
        elif isinstance(v, (list, tuple)):
            check_finite_metrics({str(i): x for i, x in enumerate(v)}, key + ".")
        elif isinstance(v, float) and not math.isfinite(v):
            raise NonFiniteResult(
                f"metric {key} is {v}: the run did not give a meaningful result (no metrics written)"
            )


def _in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def guarded(program: str, fn: Callable[[], Any], out_dir: Path) -> Any:
    """``fn()``, or, when it fails with one of the errors above, one line ``program: reason``
    on stderr and then ``sys.exit`` (a single run) or ``failed.json`` in ``out_dir`` and None
    (a job of a Hydra multirun)."""
    try:
        return fn()
    except ConfigError as e:
        reason, code = f"invalid config: {e}", EXIT_BAD_SETTING
    except CheckpointError as e:
        reason, code = str(e), EXIT_BAD_SETTING
    except (NonFiniteStateError, NonFiniteResult) as e:
        reason, code = str(e), EXIT_NON_FINITE
    line = f"{program}: {' '.join(reason.split())}"
    print(line, file=sys.stderr)
    if _in_multirun():
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / FAILED_FILE).write_text(
            json.dumps({"program": program, "error": line, "exit_code": code}, indent=2)
        )
        return None
    sys.exit(code)


class FailedJobs(Callback):
    """At the end of a multirun: one line naming how many jobs failed (each wrote its reason
    to failed.json), and exit status 1 if any did."""

    def on_multirun_end(self, config, **kwargs) -> None:
        root = Path(config.hydra.sweep.dir)
        failed = sorted(root.rglob(FAILED_FILE))
        if failed:
            first = json.loads(failed[0].read_text())["error"]
            print(
                f"{len(failed)} job(s) of the sweep in {root} failed (each folder's {FAILED_FILE} says why; "
                f"first: {first})",
                file=sys.stderr,
            )
            sys.exit(1)
