"""The GRU weight inits side by side, over every training seed committed with each (Markdown).

    python scripts/init_ablation.py [EXPERIMENT ...] [--rev REV] [--results-dir results]

For each GRU row and training seed: the init it was trained with (its train_manifest.json),
|r_f| and |v_f| (mean / max), the share within the landing limits, the test episodes that end
more than 5 m out, and, where the experiment has engine failures, the exp1 failure corner: the
episodes with the x engine failed and v0_x < -65 m/s that end more than 5 m out. Rows are read
from the results directory and, with --rev, also from that git revision (the per-gate rows
committed before the stacked default came back), so both inits appear with all their seeds.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
from pathlib import Path

import pandas as pd

from gnc_meta import experiments
from gnc_meta.common import layout
from gnc_meta.learning import LEGACY_TRAIN

CORNER_V0_X = -65.0  # [m/s] the exp1 corner: x engine failed and v0_x below this
MISS_M = 5.0  # the landing limit on |r_f|


def read(rev: str | None, path: Path) -> bytes | None:
    if rev is None:
        return path.read_bytes() if path.exists() else None
    try:
        return subprocess.run(["git", "show", f"{rev}:{path.as_posix()}"], check=True, capture_output=True).stdout
    except subprocess.CalledProcessError:
        return None


def row(rev: str | None, directory: Path) -> dict | None:
    manifest, summary = (read(rev, directory / name) for name in (layout.TRAIN_MANIFEST_FILE, layout.SUMMARY_FILE))
    episodes = read(rev, directory / layout.EPISODES_FILE)
    if manifest is None or summary is None or episodes is None:
        return None
    train, s = json.loads(manifest)["train"], json.loads(summary)
    frame = pd.read_csv(io.BytesIO(episodes), compression="gzip")
    misses = frame["r_f_norm_m"] > MISS_M
    corner = (frame["thrust_scale_x"] < 1.0) & (frame["v0_x"] < CORNER_V0_X)
    return {"init": train.get("gru_init", LEGACY_TRAIN["gru_init"]),
            "r": f"{s['position_m']['mean']:.2f} / {s['position_m']['max']:.1f}",
            "v": f"{s['velocity_mps']['mean']:.2f} / {s['velocity_mps']['max']:.2f}",
            "within": f"{100 * s['success_rate']:.2f} %", "misses": int(misses.sum()),
            "corner": int((misses & corner).sum()) if frame["thrust_scale_x"].lt(1.0).any() else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="*", default=["exp1", "exp2", "exp4"])
    parser.add_argument("--rev", help="also read the rows committed at this git revision")
    parser.add_argument("--results-dir", type=Path, default=Path("results"))
    args = parser.parse_args()
    for name in args.experiments:
        spec = experiments.get_variant(name)
        print(f"**{spec.name}**\n")
        print("| row | init | seed | \\|r_f\\| mean / max (m) | \\|v_f\\| mean / max (m/s) | within limits "
              "| beyond 5 m | corner misses |")
        print("|---|---|---|---|---|---|---|---|")
        for policy in spec.policies:
            if not policy.startswith("gru"):
                continue
            seen = set()
            for rev in ([None] + ([args.rev] if args.rev else [])):
                for seed in range(10):
                    found = row(rev, layout.seed_dir(args.results_dir, spec.name, policy, seed))
                    if found is None or (found["init"], seed) in seen:
                        continue
                    seen.add((found["init"], seed))
                    corner = "--" if found["corner"] is None else found["corner"]
                    print(f"| {policy} | {found['init']} | {seed} | {found['r']} | {found['v']} | {found['within']} "
                          f"| {found['misses']} | {corner} |")
        print()


if __name__ == "__main__":
    main()
