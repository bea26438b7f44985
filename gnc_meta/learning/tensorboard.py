"""TensorBoard logging of a training (`gnc-meta train --tensorboard DIR`), where SB3 and
CleanRL users look: one point per PPO update (the step) for every learning-curve statistic,
grouped as SB3 groups them: rollout/ (terminal |r_f| and |v_f| statistics, success rate,
return of the update's episodes), train/ (KL, clip fraction, losses, policy std, ...) and
time/ (episodes, env steps, seconds per update). A run's events go to
DIR/<experiment>/<policy> (training seed N >= 1: DIR/<experiment>/<policy>-seed<N>); a
resumed training appends to them. tensorboard is optional: without it, one line says how to
install it.
"""

from __future__ import annotations

import math
from pathlib import Path

from gnc_meta.common.errors import UserError
from gnc_meta.learning.train import CURVE_COLUMNS

ROLLOUT_KEYS = set(CURVE_COLUMNS[2:]) | {"success_rate", "return_mean"}
TIME_KEYS = {"episodes", "env_steps", "update_s"}


def run_dir(root: Path, experiment: str, policy: str, seed: int = 0) -> Path:
    return root / experiment / (policy if seed == 0 else f"{policy}-seed{seed}")


def tag(key: str) -> str:
    group = "rollout" if key in ROLLOUT_KEYS else "time" if key in TIME_KEYS else "train"
    return f"{group}/{key}"


class TensorBoardLog:
    """A SummaryWriter for one training run; `log(row)` takes a learning-curve row."""

    def __init__(self, log_dir: Path):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise UserError("--tensorboard needs the tensorboard package: pip install tensorboard") from None
        try:
            self.writer = SummaryWriter(log_dir=str(log_dir))
        except OSError as exc:
            raise UserError(f"cannot write TensorBoard logs to {log_dir} ({exc.strerror or exc})") from None
        self.log_dir = log_dir

    def log(self, row: dict) -> None:
        step = int(row["update"])
        for key, value in row.items():
            if key != "update" and isinstance(value, (int, float)) and math.isfinite(value):
                self.writer.add_scalar(tag(key), float(value), step)
        self.writer.flush()  # one flush per update: a killed training keeps its curve

    def close(self) -> None:
        self.writer.close()
