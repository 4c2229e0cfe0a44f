"""TensorBoard for training: one run per stage, named for people, with its scalars, figures
and hparams together.

A stage's run is ``<experiment>/<algorithm>/seed<N>/<stage>`` under ``tensorboard_dir``
(default ``runs/tb``); the command-line overrides that are not the experiment, algorithm or
seed (a sweep's swept keys, for instance) become one more level before the stage, so every job
of a Hydra multirun has a run of its own, named by its overrides. The stage's config hash
names its checkpoint folder and is an hparam, never part of the run's name.

Tags are grouped by what they show: ``train/`` (episode returns and the reward's parts),
``loss/``, ``eval/`` (the live evaluation), ``validation/``, ``throughput/`` (frames/s,
updates/s and the share of wall-clock spent in env steps, updates and evaluation) and
``final/`` (the stage's final metrics, which the HPARAMS tab shows as metrics).
"""

from __future__ import annotations

import hashlib
import math
import shutil
import time
from pathlib import Path

import numpy as np

# command-line keys (and hydra.*) that never change what a stage learns, or are already in the run's name
_NOT_IN_NAME = (
    "experiment",
    "algorithm",
    "seed",
    "runs_dir",
    "tensorboard_dir",
    "progress",
    "threads",
    "cache",
    "resume",
    "export",
    "device",
    "live_eval.points",
    "live_eval.gif",
    "sim.compile",
    "sim.check_finite",
    "sim.device",
    "algorithm.compile",
)
# the hparams that lead the HPARAMS table (TensorBoard sorts hparams by name, so they are numbered)
LEAD = ("1_experiment", "2_algorithm", "3_seed", "4_stage")


MAX_TAG = 120  # characters of the overrides level of a run name


def _override_key(o: str) -> str:
    return o.split("=", 1)[0].lstrip("+~")


def run_name(experiment: str, algorithm: str, seed: int, stage: str, overrides=()) -> str:
    """``<experiment>/<algorithm>/seed<N>[/<overrides>]/<stage>``: the overrides that change the
    run (sorted, comma-joined, '/' replaced by '_') form one level of their own; past ``MAX_TAG``
    characters it keeps their start and a hash of all of them."""
    kept = sorted(
        o
        for o in overrides
        if _override_key(o) not in _NOT_IN_NAME and not _override_key(o).startswith("hydra.")
    )
    parts = [str(experiment), str(algorithm), f"seed{int(seed)}"]
    if kept:
        tag = ",".join(kept).replace("/", "_").replace(" ", "")
        # a folder name has at most 255 bytes: keep the start, and a hash of all
        if len(tag) > MAX_TAG:
            tag = f"{tag[: MAX_TAG - 12]}..{hashlib.sha1(tag.encode()).hexdigest()[:10]}"
        parts.append(tag)
    return "/".join([*parts, str(stage)])


def _number(v) -> float:
    return float("nan") if v is None else float(v)


class Stopwatch:
    """Wall-clock per activity (env steps, updates, evaluation) since it started (a resumed
    stage starts it at its resumed ``frames`` and ``updates``), for the throughput scalars."""

    def __init__(self, frames: int = 0, updates: int = 0):
        self.total = {"env": 0.0, "update": 0.0, "eval": 0.0}
        self._since = dict(self.total)
        self.start = self._t_since = time.perf_counter()
        self._frames_since = frames
        self._updates_since = updates

    def shares(self) -> dict:
        """Each activity's share of the wall-clock since the start."""
        wall = max(time.perf_counter() - self.start, 1e-9)
        return {k: v / wall for k, v in self.total.items()}

    def add(self, what: str, seconds: float) -> None:
        self.total[what] += seconds

    def interval(self, frames: int, updates: int) -> dict:
        """frames/s, updates/s and shares of wall-clock since the previous call."""
        now = time.perf_counter()
        wall = max(now - self._t_since, 1e-9)
        out = {
            "frames_per_s": (frames - self._frames_since) / wall,
            "updates_per_s": (updates - self._updates_since) / wall,
        }
        for k, v in self.total.items():
            out[f"share_{k}"] = (v - self._since[k]) / wall
        self._since, self._t_since = dict(self.total), now
        self._frames_since, self._updates_since = frames, updates
        return out


class StageBoard:
    """The TensorBoard run of one stage (``torch.utils.tensorboard.SummaryWriter``).

    ``fresh=True`` (a stage trained from the start) removes the events an earlier training of
    a stage with the same run name left there, so a run never shows two trainings at once; a
    resumed stage appends to its run."""

    def __init__(self, root: str | Path, name: str, key: str, hparams: dict | None = None):
        self.name, self.key, self.base_hparams = name, key, dict(hparams or {})
        self.dir = (Path(root) / name).resolve()
        self.writer = None

    def start(self, resumed_frames: int | None = None) -> StageBoard:
        """Open the run: a stage trained from the start (``resumed_frames`` None) replaces the
        events an earlier training left under its name; a resumed one appends, and drops the
        points at and after ``resumed_frames`` that the interrupted run wrote after its last
        checkpoint (``purge_step``)."""
        from torch.utils.tensorboard import SummaryWriter

        if resumed_frames is None or _key_of(self.dir) != self.key:
            _clear(self.dir)
            resumed_frames = None
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / KEY_FILE).write_text(self.key)
        self.writer = SummaryWriter(log_dir=str(self.dir), purge_step=resumed_frames)
        return self

    def scalar(self, tag: str, value, step: int) -> None:
        if value is not None and math.isfinite(float(value)):
            self.writer.add_scalar(tag, float(value), global_step=int(step))

    def scalars(self, prefix: str, values: dict, step: int) -> None:
        for k, v in values.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                self.scalar(f"{prefix}/{k}", v, step)

    def figure(self, tag: str, fig, step: int) -> None:
        """A matplotlib figure as an image (closed afterwards)."""
        import matplotlib.pyplot as plt

        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        self.writer.add_image(tag, img, global_step=int(step), dataformats="HWC")
        plt.close(fig)

    def hparams(self, hparams: dict, metrics: dict, step: int) -> None:
        """hparams and final metrics in this run (not in a run of their own, as
        ``SummaryWriter.add_hparams`` does): the metrics are also ``final/<name>`` scalars."""
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        hp = {
            k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in hparams.items()
        }
        mt = {f"final/{k}": _number(v) for k, v in metrics.items()}
        # the session's start and end only: with no experiment summary of its own in any run,
        # TensorBoard builds the HPARAMS table from every run's hparams and scalars (it would
        # otherwise take the columns of the first run it finds)
        _, start, end = hparams_summary(hp, mt)
        self.writer.file_writer.add_summary(start)
        self.writer.file_writer.add_summary(end)
        for k, v in mt.items():
            self.scalar(k, v, step)

    def finish(self, metrics: dict, step: int, extra_hparams: dict | None = None) -> None:
        """The stage's hparams (those given at construction, then ``extra_hparams``) with its
        final metrics, then close."""
        self.hparams({**self.base_hparams, **(extra_hparams or {})}, metrics, step)
        self.close()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
            self.writer = None


KEY_FILE = "stage_key.txt"  # in a run folder: the key of the stage whose events it holds


def _key_of(d: Path) -> str | None:
    f = d / KEY_FILE
    return f.read_text().strip() if f.is_file() else None


def _clear(d: Path) -> None:
    for f in d.glob("events.out.tfevents.*"):
        f.unlink()
    (d / KEY_FILE).unlink(missing_ok=True)


def copy_run(src: Path, dst: Path, key: str) -> bool:
    """Copy a cached stage's run (``src``, which must still hold stage ``key``) to the run name
    of the experiment that reuses it, unless ``dst`` already shows that stage. The copy keeps
    its hparams: ``1_experiment`` names the experiment that trained it."""
    src, dst = src.resolve(), dst.resolve()
    if src == dst or _key_of(src) != key or _key_of(dst) == key:
        return False
    _clear(dst) if dst.is_dir() else dst.mkdir(parents=True)
    for f in src.glob("*"):
        if f.is_file():
            shutil.copy2(f, dst / f.name)
    return True


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = str(v) if isinstance(v, list) else v
    return out
