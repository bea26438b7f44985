"""Stable-Baselines3 PPO on experiment 1 (engine failure), straight from `gym.make`:
no wrapper, the action space is already Box(-1, 1).

    python examples/sb3_ppo.py --timesteps 3000000 --out exp1_sb3_ppo.zip
    gnc-meta evaluate exp1 --policy-file exp1_sb3_ppo.zip   # the 10,000 test episodes: row ext-exp1_sb3_ppo
    gnc-meta table exp1                                     # that row beside the paper's

It trains on the experiment's training environment (train=True: the engine fails at factor
2, the test at 2.5), as our own trainings do. docs/ecosystem.md explains the choices.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from stable_baselines3 import PPO

import gnc_meta

gym.register_envs(gnc_meta)  # importing gnc_meta registered gnc_meta/<Name>-v0


def arguments(description: str, out: str) -> argparse.ArgumentParser:
    """The options of both SB3 examples (sb3_recurrent_ppo.py adds its own)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--env-id", default="gnc_meta/Exp1-v0", help="any gnc_meta/<Name>-v0")
    parser.add_argument("--timesteps", type=int, default=3_000_000, help="environment steps in all")
    parser.add_argument("--n-steps", type=int, default=4096, help="environment steps per PPO update")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tensorboard", default=None, help="SB3's TensorBoard log directory (optional)")
    parser.add_argument("--out", default=out, help="where the model goes (model.save)")
    return parser


def main(argv: list[str] | None = None) -> PPO:
    args = arguments(__doc__.splitlines()[0], "exp1_sb3_ppo.zip").parse_args(argv)

    env = gym.make(args.env_id, train=True)
    # An episode lasts about 300 steps of 0.2 s, so gamma is closer to 1 than SB3's default.
    model = PPO("MlpPolicy", env, n_steps=args.n_steps, batch_size=min(256, args.n_steps), gamma=0.995,
                seed=args.seed, tensorboard_log=args.tensorboard, verbose=1)
    model.learn(total_timesteps=args.timesteps)
    model.save(args.out)
    return model


if __name__ == "__main__":
    main()
