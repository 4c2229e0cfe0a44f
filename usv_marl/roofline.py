"""A roofline account of the closed-loop core (``python -m usv_marl.bench --only roofline``).

What limits the compiled core's vehicle-steps/s at a large batch:

- **the work of one vehicle-step**, counted on the core's own step (``FleetCore._checked_step``,
  traced with ``make_fx`` at the batch measured): the bytes it must move at least (every
  input and output tensor once: state, controller state with its RBF weights, commands,
  torques) and its elementwise operations, with the transcendental ones (exp, sin, cos, ...)
  counted apart, each divided by the batch;
- **what the machine does per second**, measured in the same run: memory bandwidth (a copy
  and a triad over arrays far larger than the caches), the rate of compiled elementwise
  multiplies and adds and of compiled ``exp`` (on arrays that fit in the caches, so that
  neither waits on memory), and sgemm at 2048^3 (the matmul rate);
- **the bounds**: bandwidth / bytes, and 1 / (ops / elementwise rate + transcendentals / exp rate),
  beside the measured compiled rate at that batch.

An operation that Inductor fuses away (a view, a broadcast) counts zero; every other
elementwise aten op counts one per output element, a reduction one per input element. The
counts are of the traced graph, so they change when the physics does.
"""

from __future__ import annotations

import time

import torch

# aten ops that move no data and do no arithmetic once fused
_FREE = {
    "view",
    "_unsafe_view",
    "expand",
    "select",
    "slice",
    "unsqueeze",
    "squeeze",
    "permute",
    "t",
    "alias",
    "detach",
    "lift_fresh_copy",
    "clone",
    "_to_copy",
    "reshape",
    "unbind",
    "split",
    "split_with_sizes",
    "contiguous",
    "scalar_tensor",
    "full",
    "zeros",
    "zeros_like",
    "ones_like",
    "full_like",
    "empty",
}
# the transcendental ones: a library call (Sleef) each, not one instruction
_TRANSCENDENTAL = {"exp", "sin", "cos", "tanh", "atan2", "atan", "log", "sqrt", "rsqrt", "pow"}
_REDUCTIONS = {"sum", "amax", "amin", "any", "all", "mean", "prod"}


def _best(fn, reps: int) -> float:
    """The shortest of ``reps`` timed calls of ``fn``, s."""
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _bandwidth(n: int, reps: int) -> tuple[float, float]:
    """(copy, triad) bytes/s over float32 arrays of n elements (64 MB and more: beyond the caches)."""
    a, b, c = torch.rand(n), torch.rand(n), torch.empty(n)
    copy = 2 * 4 * n / _best(lambda: c.copy_(a), reps)
    triad = 3 * 4 * n / _best(lambda: torch.add(a, b, alpha=3.0, out=c), reps)
    return copy, triad


def machine_rates(quick: bool = False) -> dict:
    """Bandwidth (GB/s), compiled elementwise-op and exp rates (per s) and sgemm (GFLOP/s),
    measured now."""
    reps = 3 if quick else 7
    copy, triad = _bandwidth(1 << (24 if quick else 26), reps)
    k = 64  # chained multiply-adds per element, on 256k floats (1 MB: in the caches)
    x = torch.rand(1 << 18)

    def fma(v):
        for _ in range(k):
            v = v * 0.999 + 0.001
        return v

    def exps(v):
        for _ in range(16):
            v = torch.exp(-v)
        return v

    fma_c, exp_c = torch.compile(fma, dynamic=False), torch.compile(exps, dynamic=False)
    fma_rate = 2 * k * x.numel() / _best(lambda: fma_c(x), reps * 10)  # a mul and an add each
    exp_rate = 16 * x.numel() / _best(lambda: exp_c(x), reps * 10)
    m = 1024 if quick else 2048
    A, B = torch.rand(m, m), torch.rand(m, m)
    sgemm = 2 * m**3 / _best(lambda: A @ B, reps) / 1e9
    return {
        "copy_GB_per_s": copy / 1e9,
        "triad_GB_per_s": triad / 1e9,
        "elementwise_ops_per_s": fma_rate,
        "exp_per_s": exp_rate,
        "sgemm_GFLOP_per_s": sgemm,
    }


def step_work(core, u_d, r_d) -> dict:
    """Bytes at least moved and elementwise / transcendental ops of one vehicle-step of
    ``core`` (its ``_checked_step`` traced with ``make_fx`` at the core's batch)."""
    from torch.fx.experimental.proxy_tensor import make_fx

    from usv_marl.compilation import Layout

    args = (core.state, core.ctrl, core.t, core.time_offset, u_d, r_d)
    lay = Layout(args)
    out_bytes = []

    def flat_fn(*flat):
        res = core._checked_step(*lay.unflatten(list(flat)))
        ol = Layout(res).flatten(res)
        out_bytes.append(sum(x.numel() * x.element_size() for x in ol))
        return tuple(ol)

    flat = lay.flatten(args)
    gm = make_fx(flat_fn)(*flat)
    vehicles = core.state.x.numel()
    ops = trans = 0
    for node in gm.graph.nodes:
        if node.op != "call_function":
            continue
        name = getattr(node.target, "__name__", str(node.target)).split(".")[0]
        meta = node.meta.get("tensor_meta")
        if name in _FREE or meta is None or not hasattr(meta, "shape"):
            continue
        numel = 1
        for d in meta.shape:
            numel *= int(d)
        if name in _REDUCTIONS:
            src = node.args[0].meta.get("tensor_meta")
            numel = 1
            for d in src.shape:
                numel *= int(d)
        if name in _TRANSCENDENTAL:
            trans += numel
        else:
            ops += numel
    in_bytes = sum(x.numel() * x.element_size() for x in flat)
    return {
        "bytes": (in_bytes + out_bytes[-1]) / vehicles,
        "ops": ops / vehicles,
        "transcendental": trans / vehicles,
    }


def account(work: dict, rates: dict, measured: float) -> dict:
    """The two bounds (vehicle-steps/s) and the measured rate's share of the lower one."""
    bandwidth = rates["triad_GB_per_s"] * 1e9 / work["bytes"]
    compute = 1.0 / (
        work["ops"] / rates["elementwise_ops_per_s"] + work["transcendental"] / rates["exp_per_s"]
    )
    return {
        "bandwidth_bound": bandwidth,
        "compute_bound": compute,
        "bound": "compute" if compute < bandwidth else "bandwidth",
        "measured_fraction_of_bound": measured / min(bandwidth, compute),
    }
