"""The estimator service: the power-bound law (22)."""
