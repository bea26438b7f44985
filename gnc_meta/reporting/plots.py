"""Figures like the paper's: learning curves (terminal |r_f| and |v_f| statistics over
each update's episodes) and sampled closed-loop trajectories."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from gnc_meta.common import io  # noqa: E402


def learning_curves(curve: pd.DataFrame, title: str) -> plt.Figure:
    """Terminal statistics, reward and the PPO diagnostics of every update, so that a drift
    (exploration noise that does not shrink, a servo pinned at its limit) shows as it happens."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), sharex=True)
    x = curve["episodes"]

    def plot(ax, key, label, **kw):
        if key in curve:  # curves written before a column existed lack it
            ax.plot(x, curve[key], label=label, **kw)

    for ax, key, label in ((axes[0, 0], "r", "|r_f| (m)"), (axes[0, 1], "v", "|v_f| (m/s)")):
        ax.plot(x, curve[f"{key}_mean"], label="mean")
        ax.plot(x, curve[f"{key}_mean"] + curve[f"{key}_sigma"], label="mean + sigma", alpha=0.6)
        ax.plot(x, curve[f"{key}_max"], label="max", alpha=0.6)
        ax.set_yscale("log")
        ax.set_ylabel(label)
    plot(axes[1, 0], "return_mean", "mean episode reward")
    axes[1, 0].set_ylabel("reward")
    plot(axes[1, 1], "success_rate", "share earning the bonus")
    plot(axes[1, 1], "policy_std", "policy std", alpha=0.7)
    plot(axes[1, 1], "explained_variance", "value explained variance", alpha=0.7)
    axes[1, 1].set_ylim(-0.05, 1.05)
    plot(axes[2, 0], "kl", "KL")
    plot(axes[2, 0], "clip", "clip", alpha=0.7)
    plot(axes[2, 0], "lr_multiplier", "lr multiplier", alpha=0.7)
    axes[2, 0].set_yscale("log")
    plot(axes[2, 1], "value_loss", "value loss")
    axes[2, 1].set_yscale("log")
    for ax in axes.flat:
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[2]:
        ax.set_xlabel("episode")
    fig.suptitle(title + " (statistics over each update's episodes)")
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
