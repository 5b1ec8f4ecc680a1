"""PPO learner, one process per role."""
