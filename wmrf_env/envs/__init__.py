"""Environment classes (PettingZoo and Gymnasium)."""

from wmrf_env.envs.formation_env import FormationEnv, FormationParallelEnv, LeaderTrackingEnv

__all__ = ["FormationEnv", "FormationParallelEnv", "LeaderTrackingEnv"]
