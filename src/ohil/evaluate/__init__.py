"""Rollouts, metrics, plots and tables."""
