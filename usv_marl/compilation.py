"""``torch.compile`` for the package: a persistent compile cache and a fall-back to eager.

Every compiled function of usv_marl is one of three wrappers: ``Traced`` (the envs' whole
step: a pure function traced once and called without Dynamo; on the CPU, with a ``key``,
compiled ahead of time into a package that later processes load in milliseconds),
``TracedInPlace`` (the learner's update: a step that updates parameters and optimiser states
in place, traced the same way) and ``Compiled`` (``torch.compile`` behind Dynamo's guards: the
core's closed loop, a step with a learned heading policy). All three share:

- **A persistent cache.** Inductor keeps the kernels it built in ``TORCHINDUCTOR_CACHE_DIR``,
  by default a folder under the temporary directory that a reboot or a cluster node's
  clean-up wipes. Unless the user has set that variable, usv_marl points it at
  ``$XDG_CACHE_HOME/usv_marl/torchinductor`` (``~/.cache/...``), so a second process, or a
  second day, starts from the kernels already built; ``Traced``'s packages live in the same
  folder (``python -m usv_marl.bench --only envs`` measures the first step cold and warm).
- **A fall-back.** A compile that fails (no C++ compiler, an unsupported platform or torch
  build) runs the function eagerly instead, with one warning line that names the setting
  which asked for the compile, never a traceback. A pure function's failed call is simply
  run again eagerly; an error the eager function raises as well is the caller's own and
  propagates unchanged. An in-place step is never run twice: a trace that fails puts the
  state back first, and a compile that fails after the trace keeps the trace's step.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import platform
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
    compiled graph fails where the eager function does not. ``torch.compile`` is set up at the
    first call: importing Dynamo takes seconds, which an object built but never called (the
    core of a FleetTask, whose own step is a ``Traced``) does not pay."""

    def __init__(self, fn: Callable, setting: str, **options) -> None:
        use_persistent_cache()
        self.eager = fn
        self.setting = setting
        self.fell_back = False
        self._options = options
        self._fn = None

    def __call__(self, *args, **kwargs):
        if self.fell_back:
            return self.eager(*args, **kwargs)
        try:
            if self._fn is None:
                self._fn = torch.compile(self.eager, **self._options)
            return self._fn(*args, **kwargs)
        except Exception as err:
            out = self.eager(*args, **kwargs)  # raises the caller's own errors unchanged
            self.fell_back = True
            _warn_fell_back(self.setting, err)
            return out


def _first_line(err: Exception) -> str:
    """An error's message as one line for a warning: its first line, at most 160 characters."""
    return (str(err).strip().splitlines() or [type(err).__name__])[0][:160]


def _warn_fell_back(setting: str, err: Exception) -> None:
    log.warning(
        "%s=true: torch.compile failed (%s: %s); running eager instead "
        "(set %s=false to skip the attempt)",
        setting,
        type(err).__name__,
        _first_line(err),
        setting,
    )


class Layout:
    """The nesting of a tree of tuples (NamedTuples included) whose leaves are tensors or
    constants (None, bools, numbers), with ``flatten`` to the list of its tensors and
    ``unflatten`` back, each one generated Python expression (a few microseconds, where
    ``torch.utils._pytree`` takes tens for a step's state)."""

    def __init__(self, tree) -> None:
        self.signature = _signature(tree)
        paths: list[str] = []
        env: dict = {}

        def rebuild(x, path: str) -> str:
            if isinstance(x, torch.Tensor):
                paths.append(path)
                return f"f[{len(paths) - 1}]"
            if isinstance(x, tuple):
                inner = ", ".join(rebuild(v, f"{path}[{i}]") for i, v in enumerate(x))
                if type(x) is tuple:
                    return f"({inner},)" if x else "()"
                env[f"T{len(env)}"] = type(x)
                return f"T{len(env) - 1}({inner})"
            env[f"C{len(env)}"] = x
            return f"C{len(env) - 1}"

        body = rebuild(tree, "t")
        self.n = len(paths)
        self.flatten = eval(f"lambda t: [{', '.join(paths)}]", {})
        self.unflatten = eval(f"lambda f: {body}", env)


def _signature(x):
    """What a ``Layout`` depends on: the nesting, the constants, and each tensor's shape and dtype."""
    if isinstance(x, torch.Tensor):
        return (tuple(x.shape), x.dtype, x.device)
    if isinstance(x, tuple):
        return (type(x), tuple(_signature(v) for v in x))
    return ("const", x)


class Traced:
    """``fn`` (pure, over a tree of tensors) traced once and compiled by Inductor, the graph
    then called directly with the flat list of tensors: no Dynamo frame and no guards, so a
    small step's call costs about half of ``Compiled``'s (``python -m usv_marl.bench --only
    envs``). How it is compiled:

    - **with a ``key``, on the CPU: ahead of time.** ``torch.export`` and AOTInductor build a
      package (a shared library) kept in the persistent cache (``packages_dir()``), named by a
      hash of ``key``, the arguments' layout, torch's version, usv_marl's own sources, the CPU
      and the thread count. A later process with the same hash loads it in milliseconds,
      without importing the compiler or tracing (``python -m usv_marl.bench --only envs``,
      ``pettingzoo_env_startup``). ``key`` names everything ``fn`` closes over (a FleetTask:
      its config, size, device and dtype). The package checks every input's shape, stride and
      dtype at each call (``AOTI_RUNTIME_CHECK_INPUTS``);
    - **otherwise** (no key, or a CUDA input): ``make_fx`` and
      ``torch._inductor.standalone_compile`` in the process, with Inductor's kernel cache.

    The first call of each graph is checked against ``fn`` run eagerly on the same arguments
    (all outputs within float tolerance, the others equal). A loaded package that fails the
    check is built again (one warning line). A package that cannot be built (a cache folder it
    cannot write, a step that cannot be exported) or that fails the check falls back to the
    in-process compile, with one warning line. An in-process graph that fails it runs ``fn``
    eagerly from then on, as a failed trace or compile does, with ``Compiled``'s one warning
    line naming ``setting``.

    What Dynamo's guards would check is the caller's part of the contract:

    - ``fn`` reads nothing that changes after the trace except its arguments (the config and
      the objects it closes over are fixed: a FleetTask never changes either once built);
    - its Python control flow does not depend on tensor values (the tests compile the same
      steps with ``torch.compile(fullgraph=True)``, which fails where it would not hold);
    - the caller calls ``relayout()`` whenever the arguments' nesting, constants, shapes or
      dtypes may have changed (a FleetTask does after every reset and load); the next call
      then compares their ``Layout`` signature with the traced ones and traces and compiles
      again for a new one (``traces`` counts the graphs built, ``loads`` the packages loaded).
      A call with another shape that skipped ``relayout()`` fails the graph's size checks: an
      error, never a silent result.

    Strides need not match: the graph is compiled for contiguous inputs and returns dense
    tensors (contiguous, or a permutation of contiguous as ``fn`` built them); a call with an
    input of other strides (the size checks catch it) runs again on contiguous copies."""

    def __init__(self, fn: Callable, setting: str, key: str | None = None) -> None:
        use_persistent_cache()
        self.eager = fn
        self.setting = setting
        self.key = key
        self.fell_back = False
        self.traces = 0
        self.loads = 0
        self._graphs: dict = {}  # Layout signature -> (layout in, run(flat), layout out)
        self._current = None

    def relayout(self) -> None:
        """The arguments may have changed their layout: the next call checks it."""
        self._current = None

    def __call__(self, *args):
        if self.fell_back:
            return self.eager(*args)
        if self._current is None:
            sig = _signature(args)
            if sig not in self._graphs:
                try:
                    self._graphs[sig] = self._build(args)
                except Exception as err:
                    out = self.eager(*args)  # raises the caller's own errors unchanged
                    self.fell_back = True
                    _warn_fell_back(self.setting, err)
                    return out
            self._current = self._graphs[sig]
        layout, run, out = self._current
        return out.unflatten(run(layout.flatten(args)))

    def _build(self, args):
        """(layout in, run, layout out) of a graph checked against ``fn`` on ``args``."""
        layout = Layout(args)
        example = [x.contiguous() for x in layout.flatten(args)]
        want = self.eager(*args)
        out = Layout(want)
        want = out.flatten(want)
        path = None
        if self.key is not None and all(x.device.type == "cpu" for x in example):
            path = packages_dir() / f"{self._package_name(layout.signature)}.pt2"
            run = self._cached(path, example, want)
            if run is not None:
                self.loads += 1
                return layout, run, out
        run = None
        if path is not None:
            try:
                run = self._compile(layout, example, path)
                if not _same(run(example), want):
                    raise RuntimeError("the package did not give the eager step's results")
            except Exception as err:
                # no usable package (a cache folder it cannot write, a step AOTInductor cannot
                # export or runs otherwise): the in-process compile still runs the step without
                # Dynamo. If that fails too (no C++ compiler), its error is the one warning line
                # of the fall-back to eager
                path.unlink(missing_ok=True)
                run = self._compile(layout, example, None)
                log.warning(
                    "%s=true: could not build the step's package (%s: %s); compiled it in the "
                    "process instead",
                    self.setting,
                    type(err).__name__,
                    _first_line(err),
                )
        if run is None:
            run = self._compile(layout, example, None)
        if not _same(run(example), want):
            raise RuntimeError("the compiled step did not give the eager step's results")
        self.traces += 1
        return layout, run, out

    def _cached(self, path: Path, example: list, want: list):
        """run(flat) of the package at ``path`` if there is one and it gives ``want`` on
        ``example``; a damaged or stale one is deleted (one warning line), and None returned."""
        if not path.is_file():
            return None
        try:
            run = _load_package(path)
            if _same(run(example), want):
                return run
            why = "did not give the eager step's results"
        except Exception as err:  # a damaged or foreign file
            why = f"could not be loaded ({type(err).__name__})"
        log.warning("%s=true: the cached step %s %s; building it again", self.setting, path, why)
        path.unlink(missing_ok=True)
        return None

    def _package_name(self, signature) -> str:
        h = hashlib.sha256(_build_digest().encode())
        h.update(repr((self.key, signature, torch.get_num_threads())).encode())
        return h.hexdigest()[:32]

    def _compile(self, layout: Layout, example: list, path: Path | None):
        def flat_fn(*flat):
            res = self.eager(*layout.unflatten(list(flat)))
            return tuple(_dense(x) for x in Layout(res).flatten(res))

        options = codegen_options()
        if path is None:
            from torch._inductor import config, standalone_compile
            from torch.fx.experimental.proxy_tensor import make_fx

            with config.patch(options):
                graph = standalone_compile(
                    make_fx(flat_fn)(*example), example, dynamic_shapes="from_example_inputs"
                )

            def run(flat):
                try:
                    return graph(*flat)
                except AssertionError:  # Inductor's size asserts: some stride differs
                    return graph(*(x.contiguous() for x in flat))

            return run

        from torch._inductor import aoti_compile_and_package

        class Flat(torch.nn.Module):
            def forward(self, *flat):
                return flat_fn(*flat)

        program = torch.export.export(Flat(), tuple(example), strict=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.pt2")
        try:
            aoti_compile_and_package(program, package_path=str(tmp), inductor_configs=options)
            os.replace(tmp, path)  # atomic: a process beside this one loads all or nothing
        finally:
            tmp.unlink(missing_ok=True)
        return _load_package(path)


def codegen_options() -> dict:
    """Inductor settings for ``Traced``'s graphs on this machine.

    The envs' step has many loops over (E, A) with A = 1 + N agents innermost (a leader's
    value broadcast to its followers keeps the agent dimension apart). Inductor vectorizes
    such a loop through masked loads and stores of A lanes. With AVX2 on an AMD CPU those are
    ``vmaskmov`` instructions, which are slow there (a masked store is microcoded), so there
    such loops are built as plain scalar loops (docs/envs.md, "Throughput"). Elsewhere
    (AVX-512, whose masks are native, or an Intel CPU; neither measured) Inductor's default
    is kept. A package's name depends on the CPU's flags, so it is only loaded where these
    settings hold."""
    return dict(_codegen_options())  # a new dict: Inductor adds its own keys to the one it gets


@functools.cache
def _codegen_options() -> tuple:
    from torch._inductor.cpu_vec_isa import pick_vec_isa

    if str(pick_vec_isa()) == "avx2" and _cpu_vendor() == "AuthenticAMD":
        return (("cpp.enable_loop_tail_vec", False),)
    return ()


def _cpu_vendor() -> str:
    for line in _cpuinfo():
        if line.startswith("vendor_id"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def _dense(x: torch.Tensor) -> torch.Tensor:
    """``x`` itself if its elements fill its storage in some order of its dimensions (contiguous,
    or a permutation of contiguous, such as ``Out.table``'s column planes), else a contiguous copy."""
    if x.is_contiguous():
        return x
    order = sorted(range(x.dim()), key=x.stride, reverse=True)
    return x if x.permute(order).is_contiguous() else x.contiguous()


def packages_dir() -> Path:
    """Where ``Traced`` keeps its ahead-of-time packages: inside Inductor's cache folder."""
    return Path(use_persistent_cache()) / "usv_marl_packages"


@functools.cache
def _build_digest() -> str:
    """What every package depends on besides its key and layout: torch's version, the sources
    of usv_marl (a package built by other code is never loaded) and the CPU (its model and
    instruction-set flags: a package built on one node of a cluster may not run on another)."""
    h = hashlib.sha256(torch.__version__.encode())
    root = Path(__file__).parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    h.update(platform.machine().encode())
    info = _cpuinfo()
    for line in info or [platform.processor()]:
        if not info or line.startswith(("model name", "flags")):
            h.update(line.encode())
    return h.hexdigest()


@functools.cache
def _cpuinfo() -> tuple[str, ...]:
    """The first processor's lines of /proc/cpuinfo (empty where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = []
            for line in f:
                if not line.strip():
                    break
                lines.append(line)
            return tuple(lines)
    except OSError:
        return ()


def _load_package(path: Path) -> Callable[[list], list]:
    """run(flat) of an AOTInductor package, with its input checks on. The runner is torch's
    own (what ``torch._inductor.aoti_load_package`` wraps), used directly: importing
    ``torch._inductor`` takes seconds, the load milliseconds."""
    os.environ.setdefault("AOTI_RUNTIME_CHECK_INPUTS", "1")  # read once, at the first run
    loader = torch._C._aoti.AOTIModelPackageLoader(str(path), "model", False, 1, -1)

    def run(flat):
        try:
            return loader.run(flat)
        except RuntimeError as err:  # the input checks: retry only a stride mismatch
            if "stride" not in str(err):
                raise
            return loader.run([x.contiguous() for x in flat])

    return run


def _same(got, want) -> bool:
    """Whether a compiled graph's outputs are ``fn``'s: floats to a tolerance well above one
    step's rounding (relative 1e-4), everything else exactly."""
    if len(got) != len(want):
        return False
    for a, b in zip(got, want):
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.is_floating_point():
            if not torch.allclose(a, b, rtol=1e-4, atol=1e-5, equal_nan=True):
                return False
        elif not torch.equal(a, b):
            return False
    return True


def _addcdiv_scalar_tensor_(selfs, tensors1, tensors2, scalars):
    """``aten._foreach_addcdiv_.Tensor`` (Adam's step under a trace: one scale per tensor, in a
    tensor) as per-tensor ops, which Inductor's fake-tensor pass accepts and fuses."""
    aten = torch.ops.aten
    for i, (x, a, b) in enumerate(zip(selfs, tensors1, tensors2)):
        aten.add_.Tensor(x, aten.mul.Tensor(aten.div.Tensor(a, b), aten.select.int(scalars, 0, i)))


class TracedInPlace:
    """``fn(td, *flags)``, a step that reads the tensors of the TensorDict ``td`` and reads and
    updates in place a fixed set of persistent tensors (``state()``: parameters, buffers,
    optimiser states), traced once per ``flags`` with ``make_fx`` and compiled by Inductor
    (``torch._inductor.standalone_compile``). The graph's inputs are the persistent tensors
    and ``td``'s leaves; its in-place writes go to the same storage as ``fn``'s would. It is
    then called directly with those tensors: no Python between the ops, no Dynamo frame, no
    guards (a learner's update: ``python -m usv_marl.bench --only ddpg``).

    The trace is taken through the objects themselves: ``make_fx`` tracks its inputs by
    identity, so every use inside ``fn`` of a tensor that ``state()`` returns becomes a use
    of the graph's input. A tensor that ``fn`` reaches some other way (a copy, a ``.data``
    alias, a cached detached view) would be baked into the graph as a constant; the build
    refuses any such graph (and the call then falls back to eager with the one warning line
    naming ``setting``). The trace runs ``fn`` for real, so the call that traces is itself
    the step.

    The caller's part of the contract: ``state()`` returns the same tensors, in the same order,
    until it calls ``refresh()`` (after a load that replaces them); ``fn``'s control flow
    depends only on ``flags`` and on shapes (a new signature of ``td``'s keys, shapes or dtypes
    traces again); and anything ``fn`` creates lazily on its first call (an optimiser's state)
    exists before the first call of this wrapper (the agent calls ``fn`` eagerly until then)."""

    def __init__(
        self,
        fn: Callable,
        state: Callable[[], list[torch.Tensor]],
        setting: str,
        prepare: Callable[[], None] | None = None,
    ) -> None:
        use_persistent_cache()
        self.eager = fn
        self.state = state
        self.setting = setting
        self.prepare = prepare  # called before each trace (e.g. to drop cached views)
        self.fell_back = False
        self.traces = 0
        self._graphs: dict = {}
        self.refresh()

    def refresh(self) -> None:
        """The persistent tensors may have been replaced: read ``state()`` again."""
        self._state = list(self.state())
        self._detached = [t.detach() for t in self._state]

    def __call__(self, td, *flags):
        if self.fell_back:
            return self.eager(td, *flags)
        items = tuple(td.items(True, True))
        sig = (flags, tuple((k, v.shape, v.dtype, v.device) for k, v in items))
        graph = self._graphs.get(sig)
        if graph is None:
            return self._trace(td, flags, sig, [v for _, v in items])
        return graph(*self._detached, *(v for _, v in items))

    def _trace(self, td, flags, sig, leaves):
        """Trace (which is this call's step), then compile; a failure falls back to eager."""
        from torch._inductor import standalone_compile
        from torch.fx.experimental.proxy_tensor import make_fx

        if self.prepare is not None:
            self.prepare()
        self.refresh()
        backup = [t.clone() for t in self._detached]
        out = []

        def flat_fn(*_):  # the inputs are used through the objects themselves
            out.append(tuple(self.eager(td, *flags)))
            return out[-1]

        decompositions = {torch.ops.aten._foreach_addcdiv_.Tensor: _addcdiv_scalar_tensor_}
        try:
            with torch.compiler._compile_session_context():  # step counts stay tensors
                gm = make_fx(flat_fn, decomposition_table=decompositions)(*self._state, *leaves)
        except Exception as err:  # the state may be half-updated: put it back, step eagerly
            torch._foreach_copy_(self._detached, backup)
            self.fell_back = True
            _warn_fell_back(self.setting, err)
            return self.eager(td, *flags)
        result = tuple(t.detach() for t in out[-1])
        try:
            baked = [n.target for n in gm.graph.nodes if n.op == "get_attr"]
            if baked:
                raise RuntimeError(
                    f"the traced step closes over {len(baked)} tensors that are not its "
                    f"state (first: {baked[0]})"
                )
            example = [*self._detached, *leaves]
            self._graphs[sig] = standalone_compile(
                gm, example, dynamic_shapes="from_example_inputs"
            )
            self.traces += 1
        except Exception as err:  # the step is done (the trace ran it): eager from the next
            self.fell_back = True
            _warn_fell_back(self.setting, err)
        return result
