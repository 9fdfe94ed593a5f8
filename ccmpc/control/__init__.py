"""Controllers: the contraction-constrained MPC, its baselines and solvers."""
