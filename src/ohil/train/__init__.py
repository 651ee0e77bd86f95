"""The shared training loop and the per-model training tasks."""
