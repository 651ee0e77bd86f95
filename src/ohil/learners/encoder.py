"""A one-shot learner on the perceive-then-act body: the demo tells the perception what to look for.

:class:`~ohil.models.demo_encoder.DemoEncoder` maps one demonstration (a robot demo or a
demonstrator video: only its frames are read) to the context that the told rung
(:mod:`ohil.learners.perception`) is handed as a descriptor; the perception and the
controller then act exactly as on that rung. Adapting is one forward pass of the encoder.

It is told nothing (``reads`` is empty): ``adapt_to`` refuses a task, and it never reads a
demo's states, actions or any privileged field. "No adaptation" feeds the mean context of
the training demos (``unadapted``) or a zero one (``zero_context``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ohil.errors import UserError
from ohil.learners import Params, register
from ohil.learners.perception import OneShotOnBody, PerceiveActConfig
from ohil.models.demo_encoder import DemoEncoder, DemoEncoderConfig


@dataclass
class EncoderLearnerConfig:
    """The body (perception and controller) and the demo encoder."""

    body: PerceiveActConfig = field(default_factory=PerceiveActConfig)
    encoder: DemoEncoderConfig = field(default_factory=DemoEncoderConfig)

    def __post_init__(self) -> None:
        if isinstance(self.body, dict):
            self.body = PerceiveActConfig(**self.body)
        if isinstance(self.encoder, dict):
            self.encoder = DemoEncoderConfig(**self.encoder)
        if self.encoder.context_dim != self.body.perception.context_dim:
            raise UserError("the demo encoder's context must be the perception's context size")
        if self.encoder.image_size != self.body.perception.image_size:
            raise UserError("the demo encoder and the perception must read the same image size")


class DemoEncoderPolicy(OneShotOnBody):
    kind = "demo-encoder"

    def __init__(self, config: EncoderLearnerConfig):
        super().__init__(config.body)
        self.config = config
        self.encoder = DemoEncoder(config.encoder)

    @property
    def frames_read(self) -> int:
        return self.config.encoder.frames

    def demo_frames(self, images: torch.Tensor) -> torch.Tensor:
        """(T, 3, H, W) demo images -> (1, K, 3, H, W) the frames the encoder reads."""
        if images.dim() != 4:
            raise UserError(f"a demo's images are (T, 3, H, W), got shape {tuple(images.shape)}")
        return images[self.demo_indices(len(images))][None]

    def contexts(self, frames, states=None, actions=None, robot=None, create_graph: bool = True) -> torch.Tensor:
        """(B, K, 3, H, W) demo frames -> (B, D) contexts (the frames alone are read)."""
        return self.encoder(frames)

    def adapt_to(self, demo, task=None) -> Params:
        if task is not None:
            raise UserError("the demo-encoder learner is one-shot: it takes the demonstration alone (task=None)")
        with torch.no_grad():
            return {"context": self.encoder(self.demo_frames(demo.images))[0]}

    def unadapted(self) -> Params:
        """No demonstration: the mean context of the training demos."""
        return {"context": self.mean_context.clone()}

    def zero_context(self) -> Params:
        return {"context": torch.zeros_like(self.mean_context)}


@register(DemoEncoderPolicy.kind)
def build(task: dict) -> DemoEncoderPolicy:
    return DemoEncoderPolicy(EncoderLearnerConfig(**task["model"]))
