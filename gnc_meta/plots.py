"""Figures like the paper's: learning curves (terminal |r_f| and |v_f| statistics over
each update's episodes) and sampled closed-loop trajectories."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from gnc_meta import io  # noqa: E402


def learning_curves(curve: pd.DataFrame, title: str) -> plt.Figure:
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    x = curve["episodes"]
    for ax, key, label in ((axes[0, 0], "r", "|r_f| (m)"), (axes[0, 1], "v", "|v_f| (m/s)")):
        ax.plot(x, curve[f"{key}_mean"], label="mean")
        ax.plot(x, curve[f"{key}_mean"] + curve[f"{key}_sigma"], label="mean + sigma", alpha=0.6)
        ax.plot(x, curve[f"{key}_max"], label="max", alpha=0.6)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
    axes[1, 0].plot(x, curve["return_mean"])
    axes[1, 0].set_ylabel("mean episode reward")
    axes[1, 0].grid(True, alpha=0.3)
    axes[1, 1].plot(x, curve["success_rate"], label="landing success")
    axes[1, 1].plot(x, curve["clip"] * 2, label="clip x 2", alpha=0.6)
    axes[1, 1].set_ylabel("rate")
    axes[1, 1].legend()
    axes[1, 1].grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("episode")
    fig.suptitle(title + " (statistics over each update's 30 episodes)")
    fig.tight_layout()
    return fig


def trajectories(traj: pd.DataFrame, title: str) -> plt.Figure:
    fig = plt.figure(figsize=(12, 7))
    ax3d = fig.add_subplot(1, 2, 1, projection="3d")
    ax_r = fig.add_subplot(3, 2, 2)
    ax_v = fig.add_subplot(3, 2, 4)
    ax_t = fig.add_subplot(3, 2, 6)
    for _, ep in traj.groupby("episode"):
        ax3d.plot(ep["r_x"], ep["r_y"], ep["r_z"], lw=1)
        ax_r.plot(ep["t_s"], ep["r_z"], lw=1)
        ax_v.plot(ep["t_s"], (ep["v_x"] ** 2 + ep["v_y"] ** 2 + ep["v_z"] ** 2) ** 0.5, lw=1)
        ax_t.plot(ep["t_s"], (ep["thrust_x"] ** 2 + ep["thrust_y"] ** 2 + ep["thrust_z"] ** 2) ** 0.5, lw=1)
    ax3d.set_xlabel("downrange (m)")
    ax3d.set_ylabel("crossrange (m)")
    ax3d.set_zlabel("elevation (m)")
    ax_r.set_ylabel("elevation (m)")
    ax_v.set_ylabel("|v| (m/s)")
    ax_t.set_ylabel("|T| (N)")
    ax_t.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def save(fig: plt.Figure, path: Path) -> Path:
    io.atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)
    return path
