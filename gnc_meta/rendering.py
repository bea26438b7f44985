"""Frames of one landing for the Gymnasium environments' `render()`.

`draw_frame` draws the trajectory so far, side view (downrange x, altitude z) and top view
(downrange x, crossrange y), the target at the origin and the current thrust vector, into
a fixed-size RGB image, so every frame of an episode has the same shape (RecordVideo needs
that). It draws on a `FigureCanvasAgg` without pyplot, so it works with no display and
leaves matplotlib's backend alone. `HumanWindow` shows the frames in a pyplot window.
"""

from __future__ import annotations

import warnings

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

FRAME_SIZE_IN = (8.0, 4.0)  # [inch] at FRAME_DPI: 640 x 320 pixels
FRAME_DPI = 80
THRUST_ARROW = 0.2  # an arrow of full thrust spans this fraction of the view
# matplotlib backends that draw into files or buffers only: no window to show
NON_INTERACTIVE = ("agg", "cairo", "pdf", "pgf", "ps", "svg", "template")


class FrameDrawer:
    """One figure reused for every frame (creating a figure per frame is the slow part)."""

    def __init__(self):
        self.figure = Figure(figsize=FRAME_SIZE_IN, dpi=FRAME_DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        self.side, self.top = self.figure.subplots(1, 2)

    def draw(self, path: np.ndarray, thrust: np.ndarray | None, thrust_max_n: float, title: str) -> np.ndarray:
        """path (K, 3) [m] positions so far (the last is the current one); thrust (3,) [N] of
        the last step or None before the first; -> (H, W, 3) uint8."""
        current = path[-1]
        for ax, (i, j), (xlabel, ylabel) in ((self.side, (0, 2), ("downrange x (m)", "altitude z (m)")),
                                             (self.top, (0, 1), ("downrange x (m)", "crossrange y (m)"))):
            ax.clear()
            ax.plot(path[:, i], path[:, j], color="tab:blue", lw=1.2)
            ax.plot([0.0], [0.0], marker="x", color="tab:red", ms=8)  # the target
            ax.plot([current[i]], [current[j]], marker="o", color="tab:blue", ms=5)
            # The view holds the whole path and the target, with a margin.
            lo = np.minimum(path[:, [i, j]].min(axis=0), 0.0)
            hi = np.maximum(path[:, [i, j]].max(axis=0), 0.0)
            span = max(float((hi - lo).max()), 1.0)
            centre = (lo + hi) / 2
            half = 0.6 * span
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_aspect("equal", adjustable="box")
            if thrust is not None:
                scale = THRUST_ARROW * span / thrust_max_n
                ax.arrow(current[i], current[j], thrust[i] * scale, thrust[j] * scale, color="tab:orange",
                         width=0.008 * span, length_includes_head=True)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        self.figure.suptitle(title, fontsize=10)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


class HumanWindow:
    """Shows frames in a pyplot window, when matplotlib has an interactive backend (a
    display); without one, warns once and shows nothing."""

    def __init__(self, fps: float):
        import matplotlib.pyplot as plt  # only for human rendering

        self.plt, self.fps = plt, fps
        self.available = plt.get_backend().lower() not in NON_INTERACTIVE
        if not self.available:
            warnings.warn("render_mode='human' needs a display (an interactive matplotlib backend); "
                          "nothing will be shown. Use render_mode='rgb_array' to get the frames.", stacklevel=3)
        self.image = None

    def show(self, frame: np.ndarray) -> None:
        if not self.available:
            return
        if self.image is None:
            fig = self.plt.figure(figsize=FRAME_SIZE_IN, dpi=FRAME_DPI)
            ax = fig.add_axes((0, 0, 1, 1))
            ax.axis("off")
            self.image = ax.imshow(frame)
        else:
            self.image.set_data(frame)
        self.plt.pause(1.0 / self.fps)

    def close(self) -> None:
        if self.image is not None:
            self.plt.close(self.image.figure)
            self.image = None
