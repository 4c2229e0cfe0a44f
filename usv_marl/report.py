"""``python -m usv_marl.report DIR``: metrics over seeds, per setting, with bootstrap CIs.

Reads every ``metrics.json`` under DIR (an ``evaluate`` or ``train`` multirun, or any tree
of runs), takes each run's parameters from its Hydra overrides
(``.hydra/overrides.yaml`` in the run folder or its nearest parent within DIR) and/or a
flat ``params.json`` beside it (which wins), groups the runs into settings (all
parameters except seed-like ones, or ``--by KEY ...``) and writes, into ``--out``
(default ``DIR/report``): ``report.csv``, ``report.md``, ``<metric>.png`` and a
TensorBoard hparams summary in ``tb/``. A folder of ``usv_marl.train`` (a
``train_summary.json`` and no ``metrics.json``) counts as a run whose metrics are its
last stage's. See docs/report.md.

    python -m usv_marl.report multirun/evaluate/2025-01-01_12-00-00 --by guidance
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import json
import math
import re
import sys
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

Param = str | int | float | bool | None

METRICS_FILE = "metrics.json"
SUMMARY_FILE = "train_summary.json"
PARAMS_FILE = "params.json"
FAILED_FILE = "failed.json"  # a job that stopped without a result (written by usv_marl/cli.py)
OVERRIDES_FILE = Path(".hydra") / "overrides.yaml"
DEFAULT_IGNORE: tuple[str, ...] = ("seed", "hydra.*", "runs_dir", "threads", "progress")
DEFAULT_PLOT_METRIC = "cross_track_rmse_after_25s"
#: top-level keys of metrics.json that are not metrics (evaluate stores the resolved config)
NON_METRIC_KEYS = frozenset({"config"})
CI_LEVEL = 0.95
CSV_COLUMNS = (
    "metric",
    "n_runs",
    "n_valid",
    "n_missing",
    "mean",
    "std",
    "ci_low",
    "ci_high",
    "ci_method",
    "min",
    "max",
)


class ReportError(Exception):
    """Bad input or output: the CLI prints it as one line and exits with status 2."""


@dataclass(frozen=True)
class Run:
    """One run: its folder, the file its metrics came from, its parameters and metrics
    (``None``: the metric is null or non-finite in that run)."""

    folder: Path
    source: Path
    params: dict[str, Param]
    metrics: dict[str, float | None]


# --------------------------------------------------------------------------- reading


def parse_value(text: str) -> Param:
    """A Hydra override value as a Python scalar: bool, int, float, null or string."""
    s = text.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("null", "none", "~"):
        return None
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    return s


def parse_override(item: str) -> tuple[str, Param]:
    """``'+experiment=pf_target'`` -> ``('experiment', 'pf_target')``; ``'~key'`` -> ``('key', '~')``."""
    if item.startswith("~"):
        key, _, _ = item[1:].partition("=")
        return key.strip(), "~"
    key, sep, value = item.partition("=")
    return key.lstrip("+").strip(), parse_value(value) if sep else None


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None


def _read_json(path: Path) -> Any:
    try:
        return json.loads(_read_text(path))
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: invalid JSON ({e})") from None


def read_overrides(path: Path) -> dict[str, Param]:
    """The parameters in a Hydra ``overrides.yaml`` (a YAML list of ``key=value``)."""
    import yaml

    try:
        items = yaml.safe_load(_read_text(path))
    except yaml.YAMLError as e:
        raise ReportError(f"{path}: invalid YAML ({' '.join(str(e).split())})") from None
    if items is None:
        return {}
    if not isinstance(items, list) or not all(isinstance(i, str) for i in items):
        raise ReportError(f"{path}: expected a YAML list of 'key=value' strings")
    return dict(parse_override(i) for i in items)


def _param(value: Any) -> Param:
    """A params.json value as a scalar parameter (lists and dicts as compact JSON)."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def read_params_json(path: Path) -> dict[str, Param]:
    """The parameters in a ``params.json`` (a flat JSON object; nested objects are
    flattened with dots)."""
    data = _read_json(path)
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object of parameters")

    def flat(d: Mapping[str, Any], prefix: str) -> Iterable[tuple[str, Param]]:
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", _param(v)

    return dict(flat(data, ""))


def find_overrides(folder: Path, root: Path) -> Path | None:
    """``.hydra/overrides.yaml`` in ``folder`` or its nearest parent, up to ``root``."""
    for d in (folder, *folder.parents):
        if (d / OVERRIDES_FILE).is_file():
            return d / OVERRIDES_FILE
        if d == root:
            break
    return None


def load_params(folder: Path, root: Path) -> dict[str, Param]:
    """A run's parameters: its Hydra overrides, updated by its ``params.json``."""
    params: dict[str, Param] = {}
    ov = find_overrides(folder, root)
    if ov is not None:
        params.update(read_overrides(ov))
    if (folder / PARAMS_FILE).is_file():
        params.update(read_params_json(folder / PARAMS_FILE))
    return params


def flatten_metrics(obj: Any, prefix: str = "") -> dict[str, float | None]:
    """Numeric leaves of a metrics object, keys joined with dots (list items by index).
    Booleans are 0/1; null and non-finite numbers are ``None`` (missing); strings are
    not metrics; neither are the top-level keys in ``NON_METRIC_KEYS`` or ``_private``."""
    out: dict[str, float | None] = {}
    if isinstance(obj, dict):
        items: Iterable[tuple[Any, Any]] = obj.items()
    elif isinstance(obj, list):
        items = enumerate(obj)
    else:
        return out
    for k, v in items:
        key = f"{prefix}{k}"
        if not prefix and (k in NON_METRIC_KEYS or str(k).startswith("_")):
            continue
        if isinstance(v, (dict, list)):
            out.update(flatten_metrics(v, key + "."))
        elif v is None:
            out[key] = None
        elif isinstance(v, (bool, int, float)):
            x = float(v)
            out[key] = x if math.isfinite(x) else None
    return out


def read_metrics(path: Path) -> dict[str, float | None]:
    """The flattened metrics of a ``metrics.json``, or of a ``train_summary.json`` (its
    last stage's metrics)."""
    data = _read_json(path)
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object of metrics")
    if path.name == SUMMARY_FILE:
        stages = data.get("stages")
        if not isinstance(stages, list) or not stages or not isinstance(stages[-1], dict):
            raise ReportError(f"{path}: expected a non-empty 'stages' list")
        data = stages[-1].get("metrics") or {}
        if not isinstance(data, dict):
            raise ReportError(f"{path}: the last stage's 'metrics' is not a JSON object")
    return flatten_metrics(data)


def _natural_key(path: Path) -> list[Any]:
    """Sort key so that ``2_x`` comes before ``10_x``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.as_posix())]


def _summary_stage_dirs(summary: Path) -> set[Path]:
    """The stage folders a ``train_summary.json`` names (their metrics.json are not runs)."""
    try:
        stages = json.loads(summary.read_text(encoding="utf-8")).get("stages", [])
        names = [
            Path(s["dir"]) for s in stages if isinstance(s, dict) and isinstance(s.get("dir"), str)
        ]
    except (OSError, ValueError, AttributeError):
        return set()  # read_metrics reports the problem
    return {
        (p if p.is_absolute() else base / p).resolve()
        for p in names
        for base in (Path.cwd(), summary.parent)
    }


def find_run_files(root: Path) -> list[Path]:
    """Every ``metrics.json`` under ``root``, plus every ``train_summary.json`` in a
    folder without one; stage folders named by a found summary are left out."""
    metrics = sorted(root.rglob(METRICS_FILE), key=_natural_key)
    folders = {p.parent for p in metrics}
    summaries = [
        p for p in sorted(root.rglob(SUMMARY_FILE), key=_natural_key) if p.parent not in folders
    ]
    stage_dirs: set[Path] = (
        set().union(*(_summary_stage_dirs(s) for s in summaries)) if summaries else set()
    )
    kept = [p for p in metrics if p.parent.resolve() not in stage_dirs]
    return sorted(kept + summaries, key=_natural_key)


def find_runs(root: str | Path) -> list[Run]:
    """Every run under ``root`` with its parameters and metrics."""
    root = Path(root)
    if not root.exists():
        raise ReportError(f"{root}: no such directory")
    if not root.is_dir():
        raise ReportError(f"{root}: not a directory")
    files = find_run_files(root)
    if not files:
        failed = find_failed(root)
        if failed:
            raise ReportError(
                f"{root}: all {len(failed)} runs failed, none has a {METRICS_FILE} (first: {failed[0]['error']})"
            )
        raise ReportError(f"{root}: no {METRICS_FILE} under it")
    return [Run(f.parent, f, load_params(f.parent, root), read_metrics(f)) for f in files]


def find_failed(root: str | Path) -> list[dict[str, Any]]:
    """Every run under ``root`` that stopped without a result: a folder with a ``failed.json``
    (and no metrics), with its parameters and the one-line reason it gave."""
    root = Path(root)
    out = []
    for f in sorted(root.rglob(FAILED_FILE), key=_natural_key):
        if (f.parent / METRICS_FILE).is_file():
            continue  # a later rerun in the same folder gave a result
        data = _read_json(f)
        error = data.get("error", "?") if isinstance(data, dict) else "?"
        out.append(
            {
                "folder": _relative(f.parent, root),
                "params": load_params(f.parent, root),
                "error": str(error),
            }
        )
    return out


# --------------------------------------------------------------------------- statistics


def _ignored(key: str, ignore: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(key, pat) for pat in ignore)


def setting_keys(runs: Sequence[Run], by: Sequence[str] | None, ignore: Sequence[str]) -> list[str]:
    """The parameters that define a setting: ``by``, or every parameter not ignored."""
    known = sorted({k for r in runs for k in r.params})
    if by is not None:
        for k in by:
            if k not in known:
                raise ReportError(
                    f"--by {k}: no run has this parameter (known: {', '.join(known) or 'none'})"
                )
        return list(dict.fromkeys(by))
    return [k for k in known if not _ignored(k, ignore)]


_ABSENT = object()  # a setting without a value for a parameter


def _sort_value(v: Any) -> tuple[int, float, str]:
    if v is _ABSENT:
        return (0, 0.0, "")
    if isinstance(v, (bool, int, float)):
        return (1, float(v), "")
    return (2, 0.0, str(v))


def format_param(v: Param) -> str:
    """A parameter value as text: ``true``/``false``/``null`` like YAML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    return "null" if v is None else str(v)


def setting_label(setting: Mapping[str, Param]) -> str:
    """``'guidance=los, controller=rbf'``; ``'all'`` for the empty setting."""
    return ", ".join(f"{k}={format_param(v)}" for k, v in setting.items()) or "all"


def group_runs(
    runs: Sequence[Run], keys: Sequence[str]
) -> list[tuple[dict[str, Param], list[Run]]]:
    """Runs grouped by their values of ``keys`` (a run lacking a key has no value for it),
    settings sorted by those values."""
    groups: dict[str, tuple[dict[str, Param], list[Run]]] = {}
    for r in runs:
        setting = {k: r.params[k] for k in keys if k in r.params}
        ident = json.dumps(setting, sort_keys=True)
        groups.setdefault(ident, (setting, []))[1].append(r)

    def order(item: tuple[dict[str, Param], list[Run]]) -> list[tuple[int, float, str]]:
        return [_sort_value(item[0].get(k, _ABSENT)) for k in keys]

    return sorted(groups.values(), key=order)


def metric_names(runs: Sequence[Run], wanted: Sequence[str] | None) -> list[str]:
    """Metric names in order of first appearance, or those matching ``wanted`` (names or
    glob patterns such as ``followers.*.formation_time_s``), in its order."""
    names = list(dict.fromkeys(k for r in runs for k in r.metrics))
    if not names:
        raise ReportError(
            f"no numeric metric in any of the {len(runs)} runs (first: {runs[0].source})"
        )
    if wanted is None:
        return names
    out: list[str] = []
    for pat in wanted:
        hit = [n for n in names if fnmatch.fnmatchcase(n, pat)]
        if not hit:
            raise ReportError(
                f"--metric {pat}: no such metric (known: {', '.join(names[:12])}{', ...' if len(names) > 12 else ''})"
            )
        out.extend(hit)
    return list(dict.fromkeys(out))


def bootstrap_ci(
    values: np.ndarray, resamples: int, rng: np.random.Generator, level: float = CI_LEVEL
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean: resample the values with replacement
    ``resamples`` times and take the (1 - level)/2 and (1 + level)/2 quantiles of the
    resampled means (clipped to [min, max], which only removes rounding)."""
    n = values.size
    means = np.empty(resamples)
    step = max(1, 1_000_000 // n)  # bounded memory for many runs
    for i in range(0, resamples, step):
        m = min(step, resamples - i)
        means[i : i + m] = values[rng.integers(0, n, size=(m, n))].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    vmin, vmax = float(values.min()), float(values.max())
    return float(min(max(lo, vmin), vmax)), float(min(max(hi, vmin), vmax))


def summarize(
    values: Sequence[float], n_missing: int, resamples: int, rng: np.random.Generator
) -> dict[str, Any]:
    """n, mean, std (ddof=1), min, max and the bootstrap CI of one setting's values."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    row: dict[str, Any] = {
        "n_runs": n + n_missing,
        "n_valid": n,
        "n_missing": n_missing,
        "mean": None,
        "std": None,
        "ci_low": None,
        "ci_high": None,
        "ci_method": "",
        "min": None,
        "max": None,
    }
    if n == 0:
        return row
    mean = float(x.mean())
    row.update(mean=mean, min=float(x.min()), max=float(x.max()))
    if n == 1:
        row.update(ci_low=mean, ci_high=mean, ci_method="single value")
        return row
    lo, hi = bootstrap_ci(x, resamples, rng)
    row.update(std=float(x.std(ddof=1)), ci_low=lo, ci_high=hi, ci_method="bootstrap")
    return row


def _cell_rng(seed: int, label: str, metric: str) -> np.random.Generator:
    """A generator per (setting, metric): a CI does not depend on the other settings."""
    return np.random.default_rng([seed, zlib.crc32(f"{label}\0{metric}".encode())])


def aggregate(
    dir: str | Path,
    by: Sequence[str] | None = None,
    ignore: Sequence[str] = DEFAULT_IGNORE,
    metrics: Sequence[str] | None = None,
    resamples: int = 10000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """One row per metric x setting (metric-major, settings sorted by their values).

    ``by``: the parameters that define a setting (default: every parameter not matched by
    a glob in ``ignore``). ``metrics``: names or globs (default: all). Each row has
    ``setting`` (dict), ``label``, ``metric``, ``n_runs``, ``n_valid``, ``n_missing``,
    ``mean``, ``std`` (None for n_valid < 2), ``ci_low``, ``ci_high``, ``ci_method``
    (``bootstrap``, ``single value`` or ``''`` when no value is valid), ``min``, ``max``,
    ``values`` (the valid values, run order) and ``runs`` (the run folders). A run of the
    setting that lacks the metric, or has it null or non-finite, counts in ``n_missing``;
    a setting none of whose runs has the metric gets no row for it.
    """
    if resamples < 1:
        raise ReportError(f"--resamples {resamples}: must be at least 1")
    if seed < 0:
        raise ReportError(f"--seed {seed}: must be non-negative")
    root = Path(dir)
    runs = find_runs(root)
    names = metric_names(runs, metrics)
    groups = group_runs(runs, setting_keys(runs, by, ignore))
    rows: list[dict[str, Any]] = []
    for metric in names:
        for setting, members in groups:
            if not any(metric in r.metrics for r in members):
                continue
            label = setting_label(setting)
            vals = [r.metrics.get(metric) for r in members]
            valid = [v for v in vals if v is not None]
            row = {"setting": dict(setting), "label": label, "metric": metric}
            row.update(
                summarize(valid, len(vals) - len(valid), resamples, _cell_rng(seed, label, metric))
            )
            row["values"] = valid
            row["runs"] = [_relative(r.folder, root) for r in members]
            rows.append(row)
    return rows


def _relative(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root).as_posix() or "."
    except ValueError:
        return path.as_posix()


# --------------------------------------------------------------------------- writing


def _unique(items: Iterable[Any]) -> list[Any]:
    return list(dict.fromkeys(items))


def param_keys(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The union of the settings' parameter names, in first-seen order."""
    return _unique(k for r in rows for k in r["setting"])


def settings_of(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, dict[str, Param]]]:
    """The distinct (label, setting) pairs of ``rows``, in row order."""
    return list({r["label"]: r["setting"] for r in rows}.items())


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """``report.csv``: one row per setting x metric; a parameter column per parameter
    (named ``param.KEY`` if KEY clashes with a statistics column), blank where a
    setting has no value for it."""
    keys = param_keys(rows)
    pcols = [f"param.{k}" if k in CSV_COLUMNS or k == "setting" else k for k in keys]
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["setting", *pcols, *CSV_COLUMNS])
        for r in rows:
            params = [format_param(r["setting"][k]) if k in r["setting"] else "" for k in keys]
            w.writerow([r["label"], *params, *(_csv_cell(r[c]) for c in CSV_COLUMNS)])
    return path


def _num(x: float | None) -> str:
    return "" if x is None else f"{x:.4g}"


def format_cell(r: Mapping[str, Any]) -> str:
    """``mean ± std [CI lo, hi] (n=3)``; ``mean (n=1, single run: no CI)``; missing noted."""
    miss = f", {r['n_missing']} missing" if r["n_missing"] else ""
    if r["n_valid"] == 0:
        return f"— (n=0{miss})"
    if r["n_valid"] == 1:
        return f"{_num(r['mean'])} (n=1, single run: no CI{miss})"
    return f"{_num(r['mean'])} ± {_num(r['std'])} [{_num(r['ci_low'])}, {_num(r['ci_high'])}] (n={r['n_valid']}{miss})"


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|")


def markdown(
    rows: Sequence[Mapping[str, Any]],
    meta: Mapping[str, Any] | None = None,
    title: str = "Report",
    failed: Sequence[Mapping[str, Any]] = (),
) -> str:
    """``report.md``: a header, one table per metric (the settings as rows) and the runs that
    failed (listed, never averaged)."""
    keys = param_keys(rows)
    runs = _unique(run for r in rows for run in r["runs"])
    lines = [f"# {title}", ""]
    lines += [f"- {k}: {v}" for k, v in (meta or {}).items()]
    lines += [
        f"- runs: {len(runs)}, settings: {len(settings_of(rows))}, metrics: {len(_unique(r['metric'] for r in rows))}",
        "- cells: mean ± std (ddof=1) [95% percentile bootstrap CI of the mean over runs] (n = valid runs);"
        " null or non-finite values are counted as missing, not averaged.",
        "- caveat: the bootstrap CI lies within [min, max] of the runs and is too narrow for few runs:"
        " with 3 seeds it is [min, max] itself (about 75 % coverage for a symmetric distribution);"
        " read it as the spread between seeds, not a 95 % guarantee.",
        "",
    ]
    if failed:
        lines[-1:-1] = [
            f"- **failed runs: {len(failed)}** (no result; listed at the end, not in the tables)"
        ]
    for metric in _unique(r["metric"] for r in rows):
        header = keys or ["setting"]
        lines += [
            f"## {metric}",
            "",
            "| " + " | ".join(header) + " | mean ± std [95% CI] (n) |",
            "|" + "---|" * (len(header) + 1),
        ]
        for r in (r for r in rows if r["metric"] == metric):
            s = r["setting"]
            cells = [format_param(s[k]) if k in s else "" for k in keys] if keys else [r["label"]]
            lines.append("| " + " | ".join(_md_escape(c) for c in [*cells, format_cell(r)]) + " |")
        lines.append("")
    if failed:
        lines += ["## Failed runs", "", "| run | parameters | reason |", "|---|---|---|"]
        for f in failed:
            params = ", ".join(f"{k}={format_param(v)}" for k, v in f["params"].items())
            lines.append(
                "| " + " | ".join(_md_escape(c) for c in (f["folder"], params, f["error"])) + " |"
            )
        lines.append("")
    return "\n".join(lines)


def safe_name(name: str) -> str:
    """``name`` usable as a file name (letters, digits, ``._-=,``; the rest as ``_``)."""
    return re.sub(r"[^A-Za-z0-9._=,-]+", "_", name).strip("._") or "metric"


def plot_one_metric(rows: Sequence[Mapping[str, Any]], metric: str, path: Path) -> Path:
    """Point plot of one metric: per setting the mean with its CI as error bars and the
    runs' values as grey dots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["metric"] == metric]
    fig, ax = plt.subplots(figsize=(max(5.5, 1.1 * len(sel) + 2.0), 4.0))
    for i, r in enumerate(sel):
        vals = r["values"]
        if vals:
            ax.scatter(
                i + np.linspace(-0.12, 0.12, len(vals)) * (len(vals) > 1),
                vals,
                s=14,
                color="0.65",
                zorder=1,
            )
        if r["mean"] is None:
            continue
        err = [[r["mean"] - r["ci_low"]], [r["ci_high"] - r["mean"]]]
        ax.errorbar([i], [r["mean"]], yerr=err, fmt="o", color="C0", capsize=5, zorder=2)
        ax.annotate(
            f"n={r['n_valid']}" + (f" (+{r['n_missing']} missing)" if r["n_missing"] else ""),
            (i, r["mean"]),
            xytext=(8, 0),
            textcoords="offset points",
            fontsize=8,
            va="center",
        )
    ax.set_xticks(range(len(sel)), [r["label"].replace(", ", "\n") for r in sel], fontsize=8)
    ax.set_xlim(-0.6, len(sel) - 0.4)
    ax.set_ylabel(metric)
    ax.set_title(f"{metric}\nmean and 95% bootstrap CI over runs (grey: runs)", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _hparam_columns(settings: Sequence[Mapping[str, Param]]) -> dict[str, list[Any]]:
    """Per parameter, its value in every setting, with one type per parameter (what
    TensorBoard's hparams need): numbers or booleans where every setting has one, else
    text (``(none)`` where a setting has no value)."""
    cols: dict[str, list[Any]] = {}
    for k in _unique(k for s in settings for k in s):
        vals = [s.get(k, _ABSENT) for s in settings]
        if all(isinstance(v, bool) for v in vals):
            cols[k] = vals
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            cols[k] = [float(v) for v in vals]
        else:
            cols[k] = ["(none)" if v is _ABSENT else format_param(v) for v in vals]
    return cols


def _clear_event_files(tb_dir: Path) -> None:
    """Remove the TensorBoard event files (and emptied folders) of an earlier report."""
    for f in sorted(tb_dir.rglob("events.out.tfevents.*")):
        f.unlink()
    for d in sorted(
        (p for p in tb_dir.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True
    ):
        if not any(d.iterdir()):
            d.rmdir()


def write_tensorboard(rows: Sequence[Mapping[str, Any]], tb_dir: Path) -> list[Path]:
    """A TensorBoard hparams summary: one run per setting (``tb_dir/NNN-label``), its
    parameters as hparams and its means as metrics (NaN where no run is valid)."""
    from torch.utils.tensorboard import SummaryWriter

    if tb_dir.is_dir():
        _clear_event_files(tb_dir)
    settings = settings_of(rows)
    cols = _hparam_columns([s for _, s in settings])
    discrete = {k: sorted(set(v)) for k, v in cols.items() if isinstance(v[0], str)}
    metrics = _unique(r["metric"] for r in rows)
    means = {(r["label"], r["metric"]): r["mean"] for r in rows}
    out = []
    with SummaryWriter(log_dir=str(tb_dir)) as w:
        for i, (label, _) in enumerate(settings):
            hp = {k: v[i] for k, v in cols.items()} or {"setting": label}
            mv = {
                m: float("nan") if means.get((label, m)) is None else float(means[(label, m)])
                for m in metrics
            }
            name = f"{i:03d}-{safe_name(label)[:80]}"
            w.add_hparams(hp, mv, hparam_domain_discrete=discrete or None, run_name=name)
            out.append(tb_dir / name)
    return out


def default_plot_metric(rows: Sequence[Mapping[str, Any]]) -> str:
    """``cross_track_rmse_after_25s`` if present, else the first metric."""
    names = _unique(r["metric"] for r in rows)
    return DEFAULT_PLOT_METRIC if DEFAULT_PLOT_METRIC in names else names[0]


def write_report(
    rows: Sequence[Mapping[str, Any]],
    out: str | Path,
    plot_metric: str | None = None,
    meta: Mapping[str, Any] | None = None,
    tensorboard: bool = True,
    title: str = "Report",
    failed: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Path]:
    """Write ``report.csv``, ``report.md``, ``<metric>.png`` and (``tensorboard``) ``tb/``
    into ``out``; returns their paths by kind (``csv``, ``md``, ``png``, ``tb``).
    ``meta``: lines for the markdown header (e.g. the source folder and grouping)."""
    if not rows:
        raise ReportError("nothing to report (no rows)")
    metric = plot_metric or default_plot_metric(rows)
    if metric not in {r["metric"] for r in rows}:
        raise ReportError(f"--plot-metric {metric}: not among the reported metrics")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        files = {"csv": write_csv(rows, out / "report.csv")}
        (out / "report.md").write_text(markdown(rows, meta, title, failed), encoding="utf-8")
        files["md"] = out / "report.md"
        files["png"] = plot_one_metric(rows, metric, out / f"{safe_name(metric)}.png")
        if tensorboard:
            write_tensorboard(rows, out / "tb")
            files["tb"] = out / "tb"
    except OSError as e:
        raise ReportError(f"{e.filename or out}: cannot write ({e.strerror or e})") from None
    return files


# --------------------------------------------------------------------------- CLI


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of ``python -m usv_marl.report``."""
    ap = argparse.ArgumentParser(
        prog="python -m usv_marl.report", description=__doc__.splitlines()[0].split(": ", 1)[-1]
    )
    ap.add_argument("dir", type=Path, help="folder searched (recursively) for metrics.json")
    ap.add_argument("--out", type=Path, help="output folder (default: DIR/report)")
    ap.add_argument(
        "--by", nargs="+", action="extend", metavar="KEY", help="group by these parameters only"
    )
    ap.add_argument(
        "--ignore",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY",
        help=f"parameters (globs) left out of the default grouping, besides {', '.join(DEFAULT_IGNORE)}",
    )
    ap.add_argument(
        "--metric",
        nargs="+",
        action="extend",
        metavar="NAME",
        help="report only these metrics (names or globs)",
    )
    ap.add_argument(
        "--plot-metric",
        metavar="NAME",
        help=f"metric plotted (default: {DEFAULT_PLOT_METRIC} if present, else the first)",
    )
    ap.add_argument(
        "--resamples", type=int, default=10000, help="bootstrap resamples (default: 10000)"
    )
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed (default: 0)")
    ap.add_argument(
        "--no-tensorboard", action="store_true", help="skip the TensorBoard hparams summary"
    )
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 on bad input, with one line on stderr)."""
    a = parse_args(argv)
    ignore = (*DEFAULT_IGNORE, *a.ignore)
    out = a.out if a.out is not None else a.dir / "report"
    try:
        rows = aggregate(
            a.dir, by=a.by, ignore=ignore, metrics=a.metric, resamples=a.resamples, seed=a.seed
        )
        meta = {
            "source": f"`{a.dir}`",
            "grouped by": ", ".join(a.by)
            if a.by
            else f"every parameter except {', '.join(ignore)}",
            "bootstrap": f"{a.resamples} resamples, seed {a.seed}",
        }
        failed = find_failed(a.dir)
        files = write_report(
            rows,
            out,
            a.plot_metric,
            meta,
            tensorboard=not a.no_tensorboard,
            title=f"Report: {a.dir.name or a.dir}",
            failed=failed,
        )
    except ReportError as e:
        print(f"usv_marl.report: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    if failed:
        print(
            f"usv_marl.report: {len(failed)} failed run(s) listed in {files['md']}, not averaged",
            file=sys.stderr,
        )
    for p in files.values():
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
