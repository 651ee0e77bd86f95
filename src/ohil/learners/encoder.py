"""A one-shot learner on the perceive-then-act body: the demo tells the perception what to look for.

:class:`~ohil.models.demo_encoder.DemoEncoder` maps one demonstration (a robot demo or a
demonstrator video: only its frames are read) to the context that the told rung
(:mod:`ohil.learners.perception`) is handed as a descriptor; the perception and the
controller then act exactly as on that rung. Adapting is one forward pass of the encoder.

It is told nothing (``reads`` is empty): ``adapt_to`` refuses a task, and it never reads a
demo's states, actions or any privileged field. "No adaptation" feeds the mean context of
the training demos (``unadapted``) or a zero one (``zero_context``).

**Refinement** (``refine_steps``, on by default): the encoder's colour maps 0 and 1 look at
the target and the receptacle in the demo's first frame (they were taught to), and they find
them far more precisely than its regressed colours say *which* object it is. So adapting
takes a few gradient steps on the context (Adam, on the object's and the receptacle's
entries) that make the body's own heat maps, on that same first frame, peak where the
encoder looked: the cross-entropy against a Gaussian there, plus ``refine_anchor`` times the
squared distance to the encoded context. The context then names the object in the terms the
body understands. It reads the first frame alone (the heat maps never read the robot state),
so a demonstrator video and a robot demo adapt alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ohil.errors import UserError
from ohil.learners import Params, register
from ohil.learners.conditioned import DESCRIPTOR_DIM
from ohil.learners.perception import OneShotOnBody, PerceiveActConfig
from ohil.models.demo_encoder import DemoEncoder, DemoEncoderConfig


@dataclass
class EncoderLearnerConfig:
    """The body (perception and controller) and the demo encoder."""

    body: PerceiveActConfig = field(default_factory=PerceiveActConfig)
    encoder: DemoEncoderConfig = field(default_factory=DemoEncoderConfig)
    refine_steps: int = 20
    """Gradient steps that refine the encoded context on the demo's first frame (0: none;
    needs colour maps, whose first two are the looks)."""
    refine_lr: float = 0.01
    refine_anchor: float = 10.0
    """Weight of the squared distance to the encoded context in the refinement's loss."""

    def __post_init__(self) -> None:
        if isinstance(self.body, dict):
            self.body = PerceiveActConfig(**self.body)
        if isinstance(self.encoder, dict):
            self.encoder = DemoEncoderConfig(**self.encoder)
        if self.encoder.context_dim != self.body.perception.context_dim:
            raise UserError("the demo encoder's context must be the perception's context size")
        if self.encoder.image_size != self.body.perception.image_size:
            raise UserError("the demo encoder and the perception must read the same image size")
        if self.refine_steps < 0 or self.refine_lr <= 0 or self.refine_anchor < 0:
            raise UserError("refine_steps must be >= 0, refine_lr > 0 and refine_anchor >= 0")
        if self.refine_steps and self.encoder.context_dim != DESCRIPTOR_DIM:
            raise UserError(f"the refinement moves the descriptor's entries: it needs a {DESCRIPTOR_DIM}-d context")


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
        frames = self.demo_frames(demo.images)
        with torch.no_grad():
            context, logits = self.encoder.encode(frames)
        context = context[0]
        if self.config.refine_steps and logits is not None:
            context = self.refine(context, frames[0, 0], logits[0, 0])
        return {"context": context}

    def refine(self, context: torch.Tensor, first: torch.Tensor, look_logits: torch.Tensor) -> torch.Tensor:
        """The encoded (D,) ``context`` after ``refine_steps`` Adam steps that make the body's
        heat maps on the demo's ``first`` frame (3, H, W) peak where the encoder's looks
        (``look_logits`` (M, H, W), the first frame's colour maps) put the target (maps 0, on a
        pick) and the receptacle (map 1). Only their entries move; the push flag stays."""
        from ohil.models.perception import heatmap_cross_entropy, heatmap_targets

        c, perception = self.config, self.body.perception
        h, w = look_logits.shape[-2:]
        prob = torch.softmax(look_logits[:2].flatten(1), -1).reshape(2, h, w)
        v, u = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
        looks = torch.stack([(prob * u).sum((1, 2)), (prob * v).sum((1, 2))], -1)  # (2, 2) pixels
        push = perception.config.push_index is not None and float(context[perception.config.push_index]) > 0.5
        points = [1] if push else [0, 1]
        mask = torch.zeros_like(context)
        mask[10:16] = 1.0  # the receptacle's colours
        if not push:
            mask[0:10] = 1.0  # the object's colours, shape and size
        targets = None
        free = context.clone().requires_grad_(True)
        opt = torch.optim.Adam([free], lr=c.refine_lr)
        with torch.enable_grad():
            for _ in range(c.refine_steps):
                ctx = free * mask + context * (1 - mask)
                logits = perception.heatmap_logits(first[None], ctx[None])[:, points]
                if targets is None:
                    targets = heatmap_targets(looks[points][None], perception.config.image_size, logits.shape[-2:], 1.0)
                loss = heatmap_cross_entropy(logits, targets).sum() + c.refine_anchor * ((ctx - context) ** 2).sum()
                (free.grad,) = torch.autograd.grad(loss, [free])  # the body's weights get no gradient
                opt.step()
        return (free * mask + context * (1 - mask)).detach()

    def unadapted(self) -> Params:
        """No demonstration: the mean context of the training demos."""
        return {"context": self.mean_context.clone()}

    def zero_context(self) -> Params:
        return {"context": torch.zeros_like(self.mean_context)}


@register(DemoEncoderPolicy.kind)
def build(task: dict) -> DemoEncoderPolicy:
    return DemoEncoderPolicy(EncoderLearnerConfig(**task["model"]))
