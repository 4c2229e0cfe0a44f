"""Matplotlib rendering of a fleet, and a GIF helper.

``FleetRenderer`` draws one ``FleetFrame`` (poses, paths, slots, names) off-screen with
the Agg backend (``rgb_array``) or in a pyplot window (``human``). ``draw(env_index)``
takes the frame from a ``FleetTask`` (the envs' ``render``); ``frames_of_series`` builds the
frames of a recorded run (the end-of-stage GIF of training).

What is drawn, in NED (north up, east right):

* a camera that follows the fleet: a ``window`` (m) around the centre of the vessels still in
  it, widened when the fleet spreads wider, and beside it the whole route, every track so
  far and the camera's window;
* hulls at true scale and heading (CyberShip II, ``LENGTH`` x ``BEAM``) with a heading tick;
* each vehicle's path (dashed) and a trail of the last ``trail_s`` seconds;
* in formation, each follower's slot: the point of its path at bearing alpha_d + gamma_p from
  the leader (a ring, joined to the leader by a dotted line);
* labels placed so that they never overlap (greedy placement in screen space).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from usv_marl.vessel import BEAM, LENGTH

COLORS = [
    "tab:red",
    "tab:blue",
    "tab:green",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
]
# hull outline in the body frame (x forward, y starboard), in units of (LENGTH, BEAM)
HULL = np.array([[0.5, 0.0], [0.3, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.3, -0.5]])


@dataclass
class FleetFrame:
    """One picture of the fleet: ``pose`` (A, 3) of x, y (m) and psi (rad), ``paths`` (A, W, 2)
    every vehicle's route (a segment's start and end point for W = 2; NaN rows are not drawn),
    ``slots`` (A, 2) (NaN where there is none), ``active`` (A,)."""

    t: float
    pose: np.ndarray
    paths: np.ndarray
    names: list
    active: np.ndarray
    slots: np.ndarray | None = None
    title: str = ""


def slot_points(
    pose: np.ndarray, paths: np.ndarray, alpha_d: np.ndarray, gamma_p: float
) -> np.ndarray:
    """Each follower's slot: where the ray from the leader at bearing alpha_d + gamma_p meets
    the follower's path (NaN for the leader and for rays parallel to the path)."""
    out = np.full((pose.shape[0], 2), np.nan)
    p0 = pose[0, :2]
    for i in range(1, pose.shape[0]):
        b = alpha_d[i] + gamma_p
        d = np.array([math.cos(b), math.sin(b)])
        a, e = paths[i, 0], paths[i, 1] - paths[i, 0]
        m = np.array([d, -e]).T  # p0 + s d = a + k e
        if abs(np.linalg.det(m)) > 1e-9:
            s, _ = np.linalg.solve(m, a - p0)
            out[i] = p0 + s * d
    return out


class FleetRenderer:
    def __init__(
        self,
        task=None,
        human: bool = False,
        size=(8.0, 6.0),
        dpi: int = 80,
        window: float = 50.0,
        trail_s: float = 20.0,
        inset: bool = True,
    ):
        if not human:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=size, dpi=dpi)
            FigureCanvasAgg(self.fig)
        else:
            import matplotlib.pyplot as plt

            plt.ion()
            self.fig = plt.figure(figsize=size, dpi=dpi)
        self.task, self.human = task, human
        self.window, self.trail_s, self.inset = float(window), float(trail_s), inset
        self.history: list[tuple[float, np.ndarray]] = []

    # -- frames --------------------------------------------------------------------------
    def frame_of_task(self, env_index: int = 0) -> FleetFrame:
        from usv_marl.formation import route_points

        task = self.task
        pose = np.stack(
            [a[env_index].detach().cpu().double().numpy() for a in task.core.state[:3]], axis=-1
        )
        sc = task.scen
        legs = task.legs()
        slots = None
        # the slots on the legs in force, at bearings relative to the leader's leg
        if task.formation:
            seg = np.stack(
                [
                    legs.start[env_index].detach().cpu().double().numpy(),
                    legs.end[env_index].detach().cpu().double().numpy(),
                ],
                axis=1,
            )
            slots = slot_points(
                pose,
                seg,
                sc.alpha_d[env_index].detach().cpu().double().numpy(),
                float(legs.gamma_p[env_index, 0]),
            )
        t = float(task.core.t[env_index, 0])
        return FleetFrame(
            t,
            pose,
            route_points(task, env_index),
            list(task.cfg.agents),
            task.carry.active[env_index].cpu().numpy(),
            slots,
            f"{task.cfg.task}  t = {t:.1f} s",
        )

    def draw(self, env_index: int = 0):
        """Draw the task's env ``env_index``; an (H, W, 3) uint8 array (None in human mode)."""
        return self.draw_frame(self.frame_of_task(env_index))

    # -- drawing -------------------------------------------------------------------------
    def _build(self, f: FleetFrame) -> None:
        """Create the figure's artists once (per fleet size); ``draw_frame`` only moves them."""
        from matplotlib.patches import Polygon, Rectangle

        fig, A = self.fig, f.pose.shape[0]
        fig.clf()
        # the camera's view on the left, the whole route beside it (never over a vessel)
        ax = (
            fig.add_axes([0.09, 0.08, 0.62, 0.85])
            if self.inset
            else fig.add_axes([0.1, 0.08, 0.85, 0.85])
        )
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("y east (m)")
        ax.set_ylabel("x north (m)")
        ax.grid(alpha=0.3)
        self.ax, self.A = ax, A
        (
            self.a_path,
            self.a_trail,
            self.a_hull,
            self.a_tick,
            self.a_ray,
            self.a_slot,
            self.a_label,
        ) = ([] for _ in range(7))
        for i in range(A):
            col = COLORS[i % len(COLORS)]
            self.a_path.append(ax.plot([], [], "--", color=col, lw=0.8, alpha=0.5)[0])
            self.a_trail.append(ax.plot([], [], "-", color=col, lw=1.2)[0])
            self.a_hull.append(
                ax.add_patch(Polygon(np.zeros((5, 2)), closed=True, fc=col, ec=col, lw=1.0))
            )
            self.a_tick.append(ax.plot([], [], "-", color=col, lw=1.0)[0])
            self.a_ray.append(ax.plot([], [], ":", color=col, lw=0.8)[0])
            self.a_slot.append(ax.plot([], [], "o", mfc="none", mec=col, ms=9, mew=1.2)[0])
            self.a_label.append(
                ax.annotate(
                    f.names[i],
                    (0, 0),
                    textcoords="offset points",
                    xytext=(8, 6),
                    fontsize=8,
                    color=col,
                    annotation_clip=False,
                )
            )
        self.title = ax.set_title("", fontsize=10)
        self.ins = None
        if self.inset:
            ins = fig.add_axes([0.74, 0.45, 0.24, 0.48])
            ins.set_title("route", fontsize=9)
            ins.tick_params(labelsize=7)
            self.i_track = []
            for i in range(A):
                col = COLORS[i % len(COLORS)]
                ins.plot(f.paths[i, :, 1], f.paths[i, :, 0], "--", color=col, lw=0.5, alpha=0.5)
                self.i_track.append(ins.plot([], [], "-", color=col, lw=0.8)[0])
            self.i_window = ins.add_patch(Rectangle((0, 0), 1, 1, fill=False, ec="k", lw=0.8))
            ins.set_aspect("equal", adjustable="datalim")
            self.ins = ins

    def draw_frame(self, f: FleetFrame):
        if self.history and (
            f.t < self.history[-1][0] or self.history[-1][1].shape != f.pose[:, :2].shape
        ):
            self.history = []  # a new episode (or another fleet)
        self.history.append((f.t, f.pose[:, :2].copy()))
        ts = np.array([h[0] for h in self.history])
        track = np.stack([h[1] for h in self.history])  # (T, A, 2)
        recent = ts >= f.t - self.trail_s
        A = f.pose.shape[0]
        if getattr(self, "A", None) != A or len(self.history) == 1:
            self._build(f)
        ax = self.ax
        on = f.active.astype(bool) if f.active is not None else np.ones(A, bool)
        centre = f.pose[on, :2].mean(0) if on.any() else f.pose[:, :2].mean(0)
        spread = np.ptp(f.pose[on, :2], axis=0).max() if on.sum() > 1 else 0.0
        half = 0.5 * max(self.window, spread + 15.0)
        for i in range(A):
            col = COLORS[i % len(COLORS)]
            self.a_path[i].set_data(f.paths[i, :, 1], f.paths[i, :, 0])
            self.a_trail[i].set_data(track[recent, i, 1], track[recent, i, 0])
            self.a_trail[i].set_alpha(0.9 if on[i] else 0.3)
            x, y, psi = f.pose[i]
            c, s = math.cos(psi), math.sin(psi)
            bx, by = HULL[:, 0] * LENGTH, HULL[:, 1] * BEAM
            self.a_hull[i].set_xy(np.stack((y + bx * s + by * c, x + bx * c - by * s), -1))
            self.a_hull[i].set_facecolor(col if on[i] else "none")
            tick = 1.5 * LENGTH
            self.a_tick[i].set_data(
                [y + 0.5 * LENGTH * s, y + tick * s], [x + 0.5 * LENGTH * c, x + tick * c]
            )
            show_slot = (
                f.slots is not None
                and i > 0
                and bool(np.isfinite(f.slots[i]).all())
                and bool(on[i])
            )
            if show_slot:
                sx, sy = f.slots[i]
                self.a_ray[i].set_data([f.pose[0, 1], sy], [f.pose[0, 0], sx])
                self.a_slot[i].set_data([sy], [sx])
            self.a_ray[i].set_visible(show_slot)
            self.a_slot[i].set_visible(show_slot)
        ax.set_xlim(centre[1] - half, centre[1] + half)
        ax.set_ylim(centre[0] - half, centre[0] + half)
        self.title.set_text(f.title)
        ax.apply_aspect()
        self._labels(ax, f, on, self.a_label)
        if self.ins is not None:
            for i in range(A):
                self.i_track[i].set_data(track[:, i, 1], track[:, i, 0])
            self.i_window.set_bounds(centre[1] - half, centre[0] - half, 2 * half, 2 * half)
            self.ins.relim()
            self.ins.autoscale_view()
        fig = self.fig
        if self.human:
            import matplotlib.pyplot as plt

            fig.canvas.draw_idle()
            plt.pause(0.001)
            return None
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    @staticmethod
    def _labels(ax, f: FleetFrame, on: np.ndarray, artists: list, fontsize: float = 8.0) -> None:
        """Names beside the hulls, each at the first candidate offset whose box overlaps no
        label placed before it and stays inside the axes (boxes estimated from the font size, in
        points)."""
        scale = 72.0 / ax.figure.dpi
        (ax0, ay0), (ax1, ay1) = ax.get_window_extent().get_points() * scale
        placed = []
        w_char, h = 0.62 * fontsize, 1.3 * fontsize
        candidates = [
            (8, 6),
            (8, -6 - h),
            (-8, 6),
            (-8, -6 - h),
            (8, 8 + h),
            (8, -8 - 2 * h),
            (-8, 8 + h),
            (-8, -8 - 2 * h),
            (14, 10 + 2 * h),
            (14, -10 - 3 * h),
        ]
        for i in range(f.pose.shape[0]):
            px, py = ax.transData.transform((f.pose[i, 1], f.pose[i, 0])) * scale  # points
            # the vessel is out of view: so is its name
            if not (ax0 <= px <= ax1 and ay0 <= py <= ay1):
                artists[i].set_visible(False)
                continue
            artists[i].set_visible(True)
            w = w_char * len(f.names[i])
            first = None
            for dx, dy in candidates + [
                (s * 8, d * (6 + k * h)) for k in range(2, 40) for s in (1, -1) for d in (1, -1)
            ]:
                x0 = px + dx if dx > 0 else px + dx - w
                box = (x0, py + dy, x0 + w, py + dy + h)
                inside = ax0 <= box[0] and box[2] <= ax1 and ay0 <= box[1] and box[3] <= ay1
                first = first or box
                if inside and all(
                    box[2] <= b[0] or box[0] >= b[2] or box[3] <= b[1] or box[1] >= b[3]
                    for b in placed
                ):
                    break
            else:  # no free place: the nearest one
                box = first
            placed.append(box)
            artists[i].xy = (f.pose[i, 1], f.pose[i, 0])
            artists[i].set_position((box[0] - px, box[1] - py))
            artists[i].set_alpha(1.0 if on[i] else 0.5)

    def close(self):
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


def frames_of_series(
    s: dict,
    paths: np.ndarray,
    names: list,
    every: int = 20,
    alpha_d=None,
    title: str = "",
    **renderer_kw,
) -> list:
    """RGB frames of a recorded run: ``s["t"]`` (T,), ``s["x"]``, ``s["y"]``, ``s["psi"]`` (T,) or
    (T, A), every ``every``-th step; ``paths`` (A, W, 2) routes (W = 2: segments); ``alpha_d``
    (A,) marks the slots, on the legs ``s["leg"]`` (T,) or (T, A) in force (the first without it)."""
    T = len(s["t"])
    x, y, psi = (np.asarray(s[k]).reshape(T, -1) for k in ("x", "y", "psi"))
    leg = (
        np.asarray(s["leg"]).reshape(T, -1).astype(int)
        if "leg" in s
        else np.zeros((T, paths.shape[0]), int)
    )
    r = FleetRenderer(**renderer_kw)
    rows = np.arange(paths.shape[0])
    out = []
    for k in range(0, T, max(1, int(every))):
        pose = np.stack([x[k], y[k], psi[k]], -1)
        slots = None
        if alpha_d is not None:
            seg = np.stack([paths[rows, leg[k]], paths[rows, leg[k] + 1]], axis=1)
            gamma = math.atan2(*(seg[0, 1] - seg[0, 0])[::-1])
            slots = slot_points(pose, seg, np.asarray(alpha_d), gamma)
        frame = FleetFrame(
            float(s["t"][k]),
            pose,
            paths,
            names,
            np.ones(pose.shape[0], bool),
            slots,
            f"{title}  t = {float(s['t'][k]):.1f} s",
        )
        out.append(r.draw_frame(frame))
    return out


def save_gif(frames, path, fps: int = 20) -> str:
    """Write a list of (H, W, 3) uint8 frames to an animated GIF with Pillow."""
    from PIL import Image

    if not frames:
        raise ValueError("save_gif: no frames")
    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    imgs[0].save(str(path), save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return str(path)
