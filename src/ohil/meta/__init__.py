"""Meta-learning: the DAML inner step and meta-objective as pure functions."""
