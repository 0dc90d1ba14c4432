"""usv_formation: USV formation navigation with hybrid deep RL (G-PPO leader, MHA-MAPPO followers)."""

__version__ = "0.1.0"
