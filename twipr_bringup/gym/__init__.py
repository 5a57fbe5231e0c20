"""A Gymnasium environment on the ROS-free runner (optional extra: pip install .[gym]).

Importing this package registers ``twipr/Balance-v0``:

    import gymnasium as gym
    import twipr_bringup.gym  # noqa: F401  (registers the id)
    env = gym.make("twipr/Balance-v0")
    envs = gym.make_vec("twipr/Balance-v0", num_envs=8, vectorization_mode="sync")

Details, reward and termination: `twipr_bringup.gym.env` and docs/gym.md.
"""

try:
    from gymnasium.envs.registration import register
except ImportError as exc:  # the optional extra
    raise ImportError("twipr_bringup.gym needs gymnasium: pip install '.[gym]'") from exc

from twipr_bringup.gym.env import ENV_ID, LqrPolicy, TwiprBalanceEnv

__all__ = ["ENV_ID", "LqrPolicy", "TwiprBalanceEnv"]

register(id=ENV_ID, entry_point="twipr_bringup.gym.env:TwiprBalanceEnv")
