"""A stack of layers run through their functional forms.

``nn.Sequential`` calls each module through ``nn.Module.__call__``, whose bookkeeping (hooks,
forward pre-hooks, tracing checks) costs more than the layer itself for a batch of one on a
CPU: a rollout's control step spends more time there than in the controller's matrix
products. :func:`run_layers` applies the same kernels with the same parameters, so its outputs
are the module's own, bit for bit (and differentiable, under ``torch.func.functional_call``
too, which swaps the parameters it reads). A layer with hooks, or any global module hook,
goes through its own call, so hooks still fire.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.modules import module as _module


def run_layers(layers: Iterable[nn.Module], x: torch.Tensor) -> torch.Tensor:
    """``layers(x)``, each Linear, Conv2d, GroupNorm and ReLU by its functional form (any
    other module through its own call)."""
    hooked = bool(_module._global_forward_hooks or _module._global_forward_pre_hooks)
    for m in layers:
        if hooked or m._forward_hooks or m._forward_pre_hooks:
            x = m(x)
        elif type(m) is nn.Linear:
            x = F.linear(x, m.weight, m.bias)
        elif type(m) is nn.ReLU:
            x = F.relu(x, inplace=m.inplace)
        elif type(m) is nn.Conv2d:
            x = m._conv_forward(x, m.weight, m.bias)
        elif type(m) is nn.GroupNorm:
            x = F.group_norm(x, m.num_groups, m.weight, m.bias, m.eps)
        else:
            x = m(x)
    return x


def channels_last(t: torch.Tensor) -> torch.Tensor:
    """``t`` in channels-last memory (a rollout's convs run faster so on a CPU)."""
    return t.contiguous(memory_format=torch.channels_last)


def refresh_constants(constants: dict, context: torch.Tensor, make: Callable[[torch.Tensor], dict]) -> None:
    """Fill a rollout's ``constants`` with ``make(context)`` unless they were made for this very
    ``context`` (its ``"context"`` entry): empty on an episode's first frame, and made again if
    the context changes."""
    held = constants.get("context")
    if held is None or held.shape != context.shape or not torch.equal(held, context):
        constants.clear()
        constants.update(make(context))
