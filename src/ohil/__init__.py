"""ohil: one-shot hierarchical imitation learning of compound visuomotor tasks."""

__version__ = "0.1.0"
