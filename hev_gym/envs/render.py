"""Drawing the episode so far: speed trace, SOC and the power split (matplotlib, lazy).

The environments record a :class:`RenderHistory` only when a ``render_mode`` is set, so
training without rendering pays nothing. ``render_frame(env)`` draws three panels up to the
current step — the cycle's speed trace with the driven part highlighted, SOC with the
battery window, and engine / machines / friction-brake power — and returns an RGB array
(``"rgb_array"``) or shows the figure (``"human"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hev_gym.units import KMH_PER_MPS

FIGSIZE_IN = (8.0, 6.0)
DPI = 80


class RenderHistory:
    """Per-plant-step history of one episode, in arrays that grow by doubling."""

    FIELDS = ("time_s", "speed_mps", "soc", "engine_w", "machines_w", "friction_w")

    def __init__(self) -> None:
        self.trace_time_s = np.zeros(0)
        self.trace_speed_mps = np.zeros(0)
        self.soc_window = (0.0, 1.0)
        self.title = ""
        self._n = 0
        self._data = {f: np.zeros(256) for f in self.FIELDS}

    def start(
        self,
        trace_time_s: np.ndarray,
        trace_speed_mps: np.ndarray,
        soc: float,
        soc_window: tuple[float, float],
        title: str,
    ) -> None:
        """Begin an episode on the given speed trace (the whole episode's, for context)."""
        self.trace_time_s = np.asarray(trace_time_s, dtype=float)
        self.trace_speed_mps = np.asarray(trace_speed_mps, dtype=float)
        self.soc_window = soc_window
        self.title = title
        self._n = 0
        self.record(0.0, float(self.trace_speed_mps[0]) if self.trace_speed_mps.size else 0.0,
                    soc, 0.0, 0.0, 0.0)

    def record(
        self,
        time_s: float,
        speed_mps: float,
        soc: float,
        engine_w: float,
        machines_w: float,
        friction_w: float,
    ) -> None:
        """Append one plant step (machines_w: the sum over the machines, + motoring)."""
        if self._n == len(self._data["time_s"]):
            for f in self.FIELDS:
                self._data[f] = np.concatenate([self._data[f], np.zeros(self._n)])
        i = self._n
        d = self._data
        d["time_s"][i] = time_s
        d["speed_mps"][i] = speed_mps
        d["soc"][i] = soc
        d["engine_w"][i] = engine_w
        d["machines_w"][i] = machines_w
        d["friction_w"][i] = friction_w
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def array(self, field: str) -> np.ndarray:
        return self._data[field][: self._n]


def draw(history: RenderHistory, figure: Any = None) -> Any:
    """Draw ``history`` into a matplotlib Figure (a new one unless given); returns it."""
    from matplotlib.figure import Figure

    fig = figure if figure is not None else Figure(figsize=FIGSIZE_IN, dpi=DPI)
    fig.clear()
    ax_v, ax_soc, ax_p = fig.subplots(3, 1, sharex=True)
    t = history.array("time_s")
    ax_v.plot(history.trace_time_s, history.trace_speed_mps * KMH_PER_MPS, color="0.8",
              lw=1.0, label="trace")
    ax_v.plot(t, history.array("speed_mps") * KMH_PER_MPS, color="C0", lw=1.5, label="driven")
    ax_v.set_ylabel("speed [km/h]")
    ax_v.legend(loc="upper right", fontsize=7)
    ax_v.set_title(history.title, fontsize=9)
    lo, hi = history.soc_window
    ax_soc.axhspan(lo, hi, color="C2", alpha=0.08)
    ax_soc.plot(t, history.array("soc"), color="C2", lw=1.5)
    ax_soc.set_ylabel("SOC [-]")
    ax_soc.set_ylim(max(0.0, lo - 0.05), min(1.0, hi + 0.05) if hi < 1.0 else 1.02)
    ax_p.plot(t, history.array("engine_w") / 1e3, color="C3", lw=1.0, label="engine")
    ax_p.plot(t, history.array("machines_w") / 1e3, color="C1", lw=1.0, label="machines")
    ax_p.plot(t, -history.array("friction_w") / 1e3, color="0.4", lw=1.0,
              label="friction brakes")
    ax_p.axhline(0.0, color="0.7", lw=0.5)
    ax_p.set_ylabel("power [kW]")
    ax_p.set_xlabel("time [s]")
    ax_p.legend(loc="upper right", fontsize=7, ncol=3)
    if history.trace_time_s.size:
        ax_p.set_xlim(0.0, float(history.trace_time_s[-1]))
    fig.tight_layout()
    return fig


def to_rgb_array(fig: Any) -> np.ndarray:
    """The figure as an (H, W, 3) uint8 array (Agg canvas, no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def render_frame(env: Any) -> np.ndarray | None:
    """Render ``env`` (which holds ``_render_history``) per its ``render_mode``."""
    history: RenderHistory = env._render_history
    if env.render_mode == "rgb_array":
        return to_rgb_array(draw(history))
    if env.render_mode == "human":
        import matplotlib.pyplot as plt

        fig = getattr(env, "_render_figure", None)
        if fig is None or not plt.fignum_exists(fig.number):
            fig = plt.figure(figsize=FIGSIZE_IN, dpi=DPI)
            env._render_figure = fig
        draw(history, fig)
        fig.canvas.draw_idle()
        plt.pause(1e-3)
        return None
    return None
