"""The batched closed loop: the one source of truth for physics and low-level control.

``FleetCore`` holds a batch of vessels (any batch shape, e.g. (envs, vehicles)), each
with its own low-level controller state and its own disturbance phase, on one device.
One call of ``step(u_d, r_d)`` advances every vessel by one control period dt:

    commands (u_d, r_d) -> controller (eq. (3), (4)) -> tau -> saturation delta(tau)
    -> RK4 (or Euler) integration of eq. (1) with omega(t) and Delta(eta, nu)

The PettingZoo env, the TorchRL env, training and evaluation all drive this class;
nothing else in the package integrates the equations of motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from usv_marl.compilation import Compiled
from usv_marl.controller import PIDController, RBFController
from usv_marl.disturbance import ExternalForces
from usv_marl.vessel import CyberShip2, VesselState, integrate, saturate


class StepInfo(NamedTuple):
    tau_u_cmd: Tensor  # commanded, before saturation
    tau_r_cmd: Tensor
    tau_u: Tensor  # applied, delta(tau)
    tau_r: Tensor


def all_finite(s: VesselState) -> Tensor:
    """0-d bool: every vessel's state is finite (a NaN or inf propagates through the sum, so
    one reduction finds it). Pure, so a compiled step computes it inside its graph."""
    return torch.isfinite(s.x + s.y + s.psi + s.u + s.v + s.r).all()


def _vessel_name(idx: tuple, batch_shape: tuple) -> str:
    """A vessel's index in a message: batch dimensions of size 1 left out (so one vessel of a
    batch (B, 1) is "vessel i"), a bare number when one dimension remains."""
    kept = tuple(i for i, n in zip(idx, batch_shape, strict=True) if n != 1) or idx[-1:]
    return str(kept[0]) if len(kept) == 1 else str(kept)


class NonFiniteStateError(FloatingPointError):
    """Raised when a step produced a NaN or infinite state (see ``FleetCore.check_finite``);
    the message is one line naming the vessel, the time and the most likely cause."""


@dataclass
class FleetCore:
    """A batch of vessels in closed loop with their low-level controllers.

    Parameters mirror the ``vessel``, ``controller``, ``sim`` and scenario disturbance
    configs; see ``usv_marl.config`` and ``build_core``.
    """

    vessel: CyberShip2
    controller: RBFController | PIDController
    forces: ExternalForces
    tau_u_max: float
    tau_r_max: float
    batch_shape: tuple[int, ...]
    dt: float = 0.05
    substeps: int = 1
    method: str = "rk4"
    device: torch.device | str = "cpu"
    dtype: torch.dtype = torch.float32
    compile: bool = False
    check_finite: bool = True

    def __post_init__(self) -> None:
        self.batch_shape = tuple(self.batch_shape)
        self.device = torch.device(self.device)
        self.state = VesselState.zeros(self.batch_shape, self.device, self.dtype)
        self.ctrl = self.controller.init_state(self.batch_shape, self.device, self.dtype)
        self.steps = torch.zeros(self.batch_shape, device=self.device, dtype=torch.int64)
        self.time_offset = torch.zeros(self.batch_shape, device=self.device, dtype=self.dtype)
        # k_w, each vessel's factor on omega's amplitude (ExternalForces.gain)
        self.disturbance_gain = torch.ones(self.batch_shape, device=self.device, dtype=self.dtype)
        self._fn = (
            Compiled(self._checked_step, "sim.compile", dynamic=False)
            if self.compile
            else self._checked_step
        )

    # -- pure step ---------------------------------------------------------------------
    @property
    def t(self) -> Tensor:
        """Time since each vessel's last reset, s (exact multiples of dt)."""
        return self.steps.to(self.dtype) * self.dt

    def closed_loop(
        self,
        s: VesselState,
        c,
        t: Tensor,
        t0: Tensor,
        u_d: Tensor,
        r_d: Tensor,
        k_w: Tensor | float = 1.0,
    ):
        """One control period as a pure function of the state: the controller's torques for
        (u_d, r_d), saturation, disturbance (its amplitude times k_w) and uncertainty at time t
        (+ offset t0), and the integration of eq. (1); returns (state, controller state, info).
        Nothing is stored."""
        tau_u_cmd, tau_r_cmd, c = self.controller.step(c, s, u_d, r_d, self.dt)
        tau_u = saturate(tau_u_cmd, self.tau_u_max)
        tau_r = saturate(tau_r_cmd, self.tau_r_max)
        ext = self.forces.drawn(t0, k_w) if self.forces.active else None
        s = integrate(self.vessel, s, t, self.dt, tau_u, tau_r, ext, self.substeps, self.method)
        return s, c, StepInfo(tau_u_cmd, tau_r_cmd, tau_u, tau_r)

    def _checked_step(
        self, s: VesselState, c, t: Tensor, t0: Tensor, u_d: Tensor, r_d: Tensor, k_w=1.0
    ):
        """``closed_loop`` and, with ``check_finite``, its ``all_finite`` flag (None without)."""
        s, c, info = self.closed_loop(s, c, t, t0, u_d, r_d, k_w)
        return s, c, info, all_finite(s) if self.check_finite else None

    def step(self, u_d: Tensor, r_d: Tensor) -> StepInfo:
        """Advance every vessel by dt under commands u_d (m/s) and r_d (rad/s)."""
        u_d = torch.as_tensor(u_d, device=self.device, dtype=self.dtype).expand(self.batch_shape)
        r_d = torch.as_tensor(r_d, device=self.device, dtype=self.dtype).expand(self.batch_shape)
        s, c, info, finite = self._fn(
            self.state, self.ctrl, self.t, self.time_offset, u_d, r_d, self.disturbance_gain
        )
        self.commit(s, c, commands=(u_d, r_d), finite=finite)
        return info

    def commit(
        self,
        s: VesselState,
        c,
        steps: Tensor | None = None,
        commands: tuple | None = None,
        finite: Tensor | None = None,
    ) -> None:
        """Install the result (state s, controller state c) of one closed-loop step computed
        outside ``step`` (e.g. by a caller that fuses ``closed_loop`` into a larger compiled
        graph); ``steps`` is the new step counter (default: the current one + 1); ``commands``
        (u_d, r_d) of the step name the cause when the new state is not finite; ``finite`` is
        ``all_finite(s)`` when the caller computed it (inside its graph), else it is computed
        here. With ``check_finite`` reading it is the one host sync of a step."""
        if self.check_finite:
            if finite is None:
                finite = all_finite(s)
            if not bool(finite):
                self._raise_non_finite(s, commands)
        self.state, self.ctrl = s, c
        self.steps = self.steps + 1 if steps is None else steps

    def _raise_non_finite(self, s: VesselState, commands: tuple | None = None) -> None:
        """One line: which vessel, when, from which state, and what most likely caused it.
        (A NaN or inf propagates through the sum that ``commit`` checks, so one reduction and
        one host sync per step find it; this slower search runs only when there is one.)"""
        bad = ~torch.stack([torch.isfinite(x) for x in s]).all(0)
        idx = tuple(i.item() for i in bad.nonzero()[0])
        prev = ", ".join(
            f"{k}={float(x[idx]):.3g}" for k, x in zip(VesselState._fields, self.state)
        )
        bad_cmd = [
            n for n, x in zip(("u_d", "r_d"), commands or ()) if not bool(torch.isfinite(x[idx]))
        ]
        if bad_cmd:
            cause = f"its command {' and '.join(bad_cmd)} was not finite (the guidance law or policy gave NaN or inf)"
        else:
            cause = (
                f"sim.dt = {self.dt:g} s is too large for the low-level controller's gains (the closed loop with the "
                "letter's RBF gains is stable up to about 0.1 s, docs/model.md): lower sim.dt or the controller.* gains"
            )
        raise NonFiniteStateError(
            f"the state of vessel {_vessel_name(idx, self.batch_shape)} became non-finite at t = "
            f"{float(self.t[idx]) + self.dt:.2f} s (from {prev}); most likely cause: {cause}"
        )

    # -- resets ------------------------------------------------------------------------
    def reset(
        self,
        x: Tensor | float,
        y: Tensor | float,
        psi: Tensor | float,
        u: Tensor | float = 0.0,
        v: Tensor | float = 0.0,
        r: Tensor | float = 0.0,
        mask: Tensor | None = None,
        time_offset: Tensor | float = 0.0,
        disturbance_gain: Tensor | float = 1.0,
    ) -> None:
        """Put vessels at pose (x, y, psi) with velocities (u, v, r), t = 0 and a fresh
        controller, with omega's phase ``time_offset`` (s) and amplitude factor
        ``disturbance_gain``. With ``mask`` (bool, batch shape) only those vessels are reset."""
        full = lambda a: torch.as_tensor(a, device=self.device, dtype=self.dtype).expand(
            self.batch_shape
        )
        new = VesselState(*(full(a).clone() for a in (x, y, psi, u, v, r)))
        fresh = self.controller.init_state(self.batch_shape, self.device, self.dtype)
        t0, k_w = full(time_offset), full(disturbance_gain)
        if mask is None:
            self.state, self.ctrl = new, fresh
            self.steps = torch.zeros_like(self.steps)
            self.time_offset = t0.clone()
            self.disturbance_gain = k_w.clone()
        else:
            mask = mask.to(self.device).expand(self.batch_shape)
            self.state = self.state.where(mask, new)
            self.ctrl = self.controller.reset_state(self.ctrl, mask, fresh)
            self.steps = torch.where(mask, torch.zeros_like(self.steps), self.steps)
            self.time_offset = torch.where(mask, t0, self.time_offset)
            self.disturbance_gain = torch.where(mask, k_w, self.disturbance_gain)


DTYPES = {"float32": torch.float32, "float64": torch.float64}


def make_core(
    vessel_cfg, controller_cfg, sim_cfg, batch_shape, disturbance=None, uncertainty=None
) -> FleetCore:
    """Build a ``FleetCore`` from the ``vessel``, ``controller`` and ``sim`` configs and a
    scenario's ``disturbance`` / ``uncertainty`` blocks (None: both off)."""
    from usv_marl.config import check_device
    from usv_marl.controller import make_controller

    check_device(sim_cfg.device, "sim.device")  # one line naming the key, not torch's traceback
    vessel = (
        vessel_cfg.model
        if isinstance(vessel_cfg.model, CyberShip2)
        else CyberShip2(**vessel_cfg.model)
    )
    forces = ExternalForces(
        disturbance=bool(disturbance is not None and disturbance.enabled),
        disturbance_scale=float(disturbance.scale) if disturbance is not None else 1.0,
        uncertainty=bool(uncertainty is not None and uncertainty.enabled),
        uncertainty_scale=float(uncertainty.scale) if uncertainty is not None else 1.0,
    )
    return FleetCore(
        vessel=vessel,
        controller=make_controller(
            controller_cfg, vessel, vessel_cfg.tau_u_max, vessel_cfg.tau_r_max
        ),
        forces=forces,
        tau_u_max=vessel_cfg.tau_u_max,
        tau_r_max=vessel_cfg.tau_r_max,
        batch_shape=tuple(batch_shape),
        dt=sim_cfg.dt,
        substeps=sim_cfg.substeps,
        method=sim_cfg.method,
        device=sim_cfg.device,
        dtype=DTYPES[sim_cfg.dtype],
        compile=sim_cfg.compile,
        check_finite=sim_cfg.check_finite,
    )
