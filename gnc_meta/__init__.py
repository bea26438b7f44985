"""gnc-meta: adaptive guidance with reinforcement meta-learning, reproduced.

Importing the package registers its Gymnasium environments, gnc_meta/<Name>-v0 for every
experiment (gnc_meta.envs), as Gymnasium 1.x users expect:

    import gymnasium as gym
    import gnc_meta
    gym.register_envs(gnc_meta)  # a no-op that keeps the import from looking unused
    env = gym.make("gnc_meta/Exp1-v0")
"""

__version__ = "0.1.0"  # before the import below: modules it imports read it

from gnc_meta.registration import register_envs as _register_envs  # noqa: E402

_register_envs()
