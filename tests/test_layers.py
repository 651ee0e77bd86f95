"""The functional layer runner: the same numbers as the modules, hooks still honoured."""

from __future__ import annotations

import torch
from torch import nn

from ohil.models.layers import run_layers


def test_run_layers_gives_the_modules_numbers_and_gradients():
    torch.manual_seed(0)
    mlp = nn.Sequential(nn.Linear(5, 8), nn.ReLU(), nn.Linear(8, 3), nn.Tanh())
    convs = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1, stride=2), nn.GroupNorm(2, 4), nn.ReLU(), nn.Conv2d(4, 1, 1))
    x, img = torch.rand(4, 5, requires_grad=True), torch.rand(2, 3, 9, 9)
    assert torch.equal(run_layers(mlp, x), mlp(x)) and torch.equal(run_layers(convs, img), convs(img))
    (g_fast,) = torch.autograd.grad(run_layers(mlp, x).sum(), x)
    (g_call,) = torch.autograd.grad(mlp(x).sum(), x)
    assert torch.equal(g_fast, g_call)
    params = {k: v * 2 for k, v in mlp.named_parameters()}  # functional_call swaps what it reads
    swapped = torch.func.functional_call(mlp, params, (x,))
    assert torch.equal(
        torch.func.functional_call(_Runner(mlp), {f"layers.{k}": v for k, v in params.items()}, (x,)), swapped
    )


def test_run_layers_calls_a_hooked_layer_through_its_module():
    mlp = nn.Sequential(nn.Linear(5, 8), nn.ReLU())
    seen = []
    handle = mlp[0].register_forward_hook(lambda m, args, out: seen.append(out))
    run_layers(mlp, torch.rand(2, 5))
    assert len(seen) == 1
    handle.remove()
    run_layers(mlp, torch.rand(2, 5))
    assert len(seen) == 1


class _Runner(nn.Module):
    def __init__(self, layers):
        super().__init__()
        self.layers = layers

    def forward(self, x):
        return run_layers(self.layers, x)
