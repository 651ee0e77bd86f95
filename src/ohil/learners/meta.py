"""Registry entries for the meta-learners: DAML (``daml``) and the LSTM baseline (``lstm``)."""

from __future__ import annotations

from ohil.learners import register
from ohil.meta.adapt import AdaptConfig
from ohil.meta.learner import MetaLearner, MetaLearnerConfig
from ohil.meta.lstm import LSTMLearner, LSTMLearnerConfig
from ohil.models.policy import AdaptationLossConfig, PolicyConfig


@register(MetaLearner.kind)
def build_daml(task: dict) -> MetaLearner:
    c = task["learner"]
    return MetaLearner(
        MetaLearnerConfig(
            PolicyConfig(**c["policy"]),
            AdaptationLossConfig(**c["adaptation_loss"]),
            AdaptConfig(**c["adapt"]),
            c["pose_weight"],
            c.get("pose_target", "final"),
        )
    )


@register(LSTMLearner.kind)
def build_lstm(task: dict) -> LSTMLearner:
    c = task["learner"]
    return LSTMLearner(
        LSTMLearnerConfig(PolicyConfig(**c["policy"]), c["hidden"], c["pose_weight"], c.get("pose_target", "final"))
    )
