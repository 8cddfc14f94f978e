"""qoselm-mj: Q-OSELM and PSO-ELM obstacle avoidance for a MuJoCo wheeled robot."""

__version__ = "0.1.0"
