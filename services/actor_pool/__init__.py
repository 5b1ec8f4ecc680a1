"""actor-pool workers: batched MJX rollouts, trajectories out."""
