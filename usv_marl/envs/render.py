"""Matplotlib rendering of a ``FleetTask`` episode, and a GIF helper.

``rgb_array`` draws off-screen with the Agg backend; ``human`` opens a pyplot window.
Drawn: every vehicle's path (dashed), the hulls as oriented polygons (NED: x north is
up, y east is right), trails since the last reset and, in the formation task, each
follower's slot (the ray from the leader at bearing alpha_d + gamma_p).
"""

from __future__ import annotations

import math

import numpy as np

COLORS = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]
HULL = np.array([[1.0, 0.0], [0.3, 0.35], [-0.8, 0.35], [-0.8, -0.35], [0.3, -0.35]])  # body frame, in hull lengths


class FleetRenderer:
    def __init__(self, task, human: bool = False, size=(6.0, 4.0), dpi: int = 80, hull_length: float = 2.5):
        import matplotlib

        if not human:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=size, dpi=dpi)
            FigureCanvasAgg(self.fig)
        else:
            import matplotlib.pyplot as plt

            plt.ion()
            self.fig = plt.figure(figsize=size, dpi=dpi)
        self._mpl = matplotlib
        self.task = task
        self.human = human
        self.hull_length = hull_length
        self.trails: list[list[np.ndarray]] = []
        self._last_t = None

    def draw(self, env_index: int = 0):
        from matplotlib.patches import Polygon

        task = self.task
        st = np.stack([a[env_index].detach().cpu().double().numpy() for a in task.core.state], axis=-1)  # (A, 6)
        t = float(task.core.t[env_index, 0])
        if self._last_t is None or t < self._last_t:
            self.trails = []
        self._last_t = t
        self.trails.append(st[:, :2].copy())
        scen = task.scen
        start = scen.start[env_index].detach().cpu().double().numpy()
        end = scen.end[env_index].detach().cpu().double().numpy()
        gamma = float(scen.gamma_p[env_index, 0])
        alpha_d = scen.alpha_d[env_index].detach().cpu().double().numpy()
        active = task.carry.active[env_index].cpu().numpy()
        names = task.cfg.agents

        fig = self.fig
        fig.clf()
        ax = fig.add_subplot(111)
        # plot east (y) on the horizontal axis and north (x) on the vertical one
        trail = np.stack(self.trails)  # (T, A, 2)
        for i in range(task.A):
            col = COLORS[i % len(COLORS)]
            ax.plot([start[i, 1], end[i, 1]], [start[i, 0], end[i, 0]], "--", color=col, lw=0.8, alpha=0.6)
            ax.plot(trail[:, i, 1], trail[:, i, 0], "-", color=col, lw=1.0, alpha=0.8 if active[i] else 0.3)
            x, y, psi = st[i, 0], st[i, 1], st[i, 2]
            c, s = math.cos(psi), math.sin(psi)
            pts = HULL * self.hull_length
            north = x + pts[:, 0] * c - pts[:, 1] * s
            east = y + pts[:, 0] * s + pts[:, 1] * c
            ax.add_patch(Polygon(np.stack((east, north), -1), closed=True, fc=col if active[i] else "none", ec=col, alpha=0.9))
            ax.annotate(names[i], (y, x), textcoords="offset points", xytext=(4, 4), fontsize=7, color=col)
            if task.formation and i > 0:
                d = float(np.hypot(*(st[i, :2] - st[0, :2])))
                b = alpha_d[i] + gamma
                ax.plot([st[0, 1], st[0, 1] + d * math.sin(b)], [st[0, 0], st[0, 0] + d * math.cos(b)], ":", color=col, lw=0.8)
                ax.plot(st[0, 1] + d * math.sin(b), st[0, 0] + d * math.cos(b), "x", color=col, ms=5)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("y east (m)")
        ax.set_ylabel("x north (m)")
        ax.set_title(f"{task.cfg.task}  t = {t:.2f} s", fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        if self.human:
            import matplotlib.pyplot as plt

            fig.canvas.draw_idle()
            plt.pause(0.001)
            return None
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())
        return buf[..., :3].copy()

    def close(self):
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


def save_gif(frames, path, fps: int = 20) -> str:
    """Write a list of (H, W, 3) uint8 frames to an animated GIF with Pillow."""
    from PIL import Image

    if not frames:
        raise ValueError("save_gif: no frames")
    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    imgs[0].save(str(path), save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return str(path)
