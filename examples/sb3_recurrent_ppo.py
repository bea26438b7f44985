"""sb3-contrib RecurrentPPO (an LSTM policy, the closest SB3 has to the paper's meta-RL GRU)
on experiment 1 (engine failure): the recurrent state lets the policy infer which engine
failed from how the lander responds.

    python examples/sb3_recurrent_ppo.py --timesteps 3000000 --out exp1_recurrent_ppo.zip
    gnc-meta evaluate exp1 --policy-file exp1_recurrent_ppo.zip   # row ext-exp1_recurrent_ppo
    gnc-meta table exp1

The evaluation carries the LSTM state through each test episode, as a Gymnasium rollout does.
"""

from __future__ import annotations

import gymnasium as gym
from sb3_contrib import RecurrentPPO
from sb3_ppo import arguments  # examples/sb3_ppo.py, beside this file

import gnc_meta

gym.register_envs(gnc_meta)


def main(argv: list[str] | None = None) -> RecurrentPPO:
    parser = arguments(__doc__.splitlines()[0], "exp1_recurrent_ppo.zip")
    parser.add_argument("--lstm-size", type=int, default=64, help="LSTM hidden units")
    args = parser.parse_args(argv)

    env = gym.make(args.env_id, train=True)
    model = RecurrentPPO("MlpLstmPolicy", env, n_steps=args.n_steps, batch_size=min(256, args.n_steps),
                         gamma=0.995, policy_kwargs={"lstm_hidden_size": args.lstm_size}, seed=args.seed,
                         tensorboard_log=args.tensorboard, verbose=1)
    model.learn(total_timesteps=args.timesteps)
    model.save(args.out)
    return model


if __name__ == "__main__":
    main()
