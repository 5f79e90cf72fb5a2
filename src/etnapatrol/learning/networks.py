"""Q-networks of the study (thesis 5.1.1, Fig. 5.25 and Table 5.1; SPEC §4).

Two kinds, both ending in a linear layer with one Q-value per action and *no* activation on it
(a ReLU there, seen in peer code, makes negative Q-values unreachable while every patrol reward
can be negative):

- ``conv`` for image observations (C, H, W), the thesis network::

      Conv2d(C -> F, 5x5, stride 2) ELU -> Flatten -> Linear L1 ELU -> Linear L2 ELU -> Linear n_actions

- ``mlp`` for vector observations (obs_dim,), e.g. the ``position`` state::

      Linear obs_dim -> L1 ELU -> Linear L2 ELU -> Linear n_actions

The size multiplier ``size`` picks (F, L1, L2) from Table 5.1; ``dueling=True`` replaces the last
layer by a dueling head (Wang et al. 2016): Q = V + A - mean(A).

Padding of the convolution: none (``padding=0``, Keras' ``"valid"``). On the 16 x 15 Etna grid the
5x5 / stride-2 convolution then gives a 6 x 6 map, 8 * 36 = 288 features, and the x1 network has
1,354,344 parameters: the "1.35 M parameters" of the thesis network. ``"same"`` padding would give
an 8 x 8 map and 1.58 M parameters. Other paddings can be asked for with ``conv_padding``.

That geometry never sees the last row of Etna: an unpadded 5 x 5, stride-2 convolution over 16
rows covers rows 0..14 only (a length L is covered whole only when L - 5 is even), so row 15
changes no Q-value at all (:func:`cell_sensitivity` measures it; the Keras network of the thesis'
appendix has the same geometry). ``conv_padding=2`` sees every cell; the drone-centred ``ego``
view (2H - 1 by 2W - 1, odd) is covered whole either way.

:func:`describe_network` lists the layers (name, kind, input and output shapes, parameters,
activation) by running a dummy observation through the model, so that diagrams of the networks
(Fig. 5.25) are drawn from this code rather than from a hand-written table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

__all__ = [
    "NETWORK_SIZES",
    "NETWORK_KINDS",
    "QNetwork",
    "DuelingHead",
    "LayerInfo",
    "layer_sizes",
    "infer_network_kind",
    "check_network_input",
    "build_q_network",
    "describe_network",
    "count_parameters",
    "cell_sensitivity",
]

#: Table 5.1: size multiplier -> (filters F, linear neurons L1, linear neurons L2).
NETWORK_SIZES: dict[float, tuple[int, int, int]] = {
    2.0: (16, 2048, 2048),
    1.0: (8, 1024, 1024),
    0.5: (4, 512, 512),
    0.25: (2, 256, 256),
    0.1: (1, 128, 128),
}

NETWORK_KINDS = ("conv", "mlp", "auto")

CONV_KERNEL_SIZE = 5
CONV_STRIDE = 2


def layer_sizes(size: float) -> tuple[int, int, int]:
    """(F, L1, L2) of the Table 5.1 size multiplier ``size`` (x2, x1, x0.5, x0.25, x0.1)."""
    for key, sizes in NETWORK_SIZES.items():
        if abs(float(size) - key) < 1e-9:
            return sizes
    raise ValueError(
        f"network_size={size!r} is not a size of thesis Table 5.1; use one of "
        f"{sorted(NETWORK_SIZES)}"
    )


def infer_network_kind(obs_shape: Sequence[int]) -> str:
    """``conv`` for an image observation (C, H, W), ``mlp`` for a vector (obs_dim,)."""
    if len(obs_shape) == 3:
        return "conv"
    if len(obs_shape) == 1:
        return "mlp"
    raise ValueError(
        f"observation shape {tuple(obs_shape)} fits neither network: 'conv' takes (C, H, W) and "
        f"'mlp' takes (obs_dim,); flatten the observation (gymnasium.wrappers.FlattenObservation)"
    )


def _conv_output_size(length: int, padding: int) -> int:
    return (length + 2 * padding - CONV_KERNEL_SIZE) // CONV_STRIDE + 1


def check_network_input(kind: str, obs_shape: Sequence[int], conv_padding: int = 0) -> str:
    """Check that network ``kind`` can take observations of ``obs_shape``; return the kind used.

    Raises ``ValueError`` naming the problem and the fix (wrong rank, grid smaller than the
    5x5 kernel, unknown kind).
    """
    obs_shape = tuple(int(n) for n in obs_shape)
    if kind not in NETWORK_KINDS:
        raise ValueError(f"network={kind!r} is unknown; use one of {NETWORK_KINDS}")
    if kind == "auto":
        kind = infer_network_kind(obs_shape)
    if kind == "conv":
        if len(obs_shape) != 3:
            raise ValueError(
                f"network='conv' takes image observations (C, H, W), got shape {obs_shape}; use "
                f"network='mlp' for a vector observation (e.g. obs='position')"
            )
        _, height, width = obs_shape
        if min(_conv_output_size(height, conv_padding), _conv_output_size(width, conv_padding)) < 1:
            raise ValueError(
                f"network='conv' needs an image of at least {CONV_KERNEL_SIZE}x{CONV_KERNEL_SIZE} "
                f"cells (5x5 kernel, padding {conv_padding}), got {height}x{width}; use a larger "
                f"map, conv_padding=2 or network='mlp'"
            )
    if kind == "mlp" and len(obs_shape) != 1:
        raise ValueError(
            f"network='mlp' takes vector observations (obs_dim,), got shape {obs_shape}; use "
            f"network='conv' for images or flatten the observation"
        )
    return kind


class DuelingHead(nn.Module):
    """Dueling head: Q(s, a) = V(s) + A(s, a) - mean_a A(s, a) (Wang et al. 2016)."""

    def __init__(self, in_features: int, n_actions: int) -> None:
        super().__init__()
        self.value = nn.Linear(in_features, 1)
        self.advantage = nn.Linear(in_features, n_actions)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        advantage = self.advantage(features)
        return self.value(features) + advantage - advantage.mean(dim=1, keepdim=True)


class QNetwork(nn.Module):
    """A feature ``body`` (``nn.Sequential``) followed by a linear or dueling Q ``head``.

    ``forward`` maps a float batch of observations (B, *obs_shape) to Q-values (B, n_actions).
    """

    def __init__(self, body: nn.Sequential, head: nn.Module, kind: str, obs_shape: tuple[int, ...],
                 n_actions: int) -> None:
        super().__init__()
        self.body = body
        self.head = head
        self.kind = kind
        self.obs_shape = tuple(obs_shape)
        self.n_actions = int(n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(obs))


def build_q_network(kind: str, obs_shape: Sequence[int], n_actions: int, size: float = 1.0,
                    dueling: bool = False, conv_padding: int = 0) -> QNetwork:
    """Build a Q-network (SPEC §4, thesis Fig. 5.25 / Table 5.1).

    Parameters
    ----------
    kind:
        ``"conv"`` (image obs (C, H, W)), ``"mlp"`` (vector obs (obs_dim,)) or ``"auto"`` (chosen
        from the rank of ``obs_shape``).
    obs_shape:
        Shape of one observation.
    n_actions:
        Number of discrete actions (8 moves in the patrol env).
    size:
        Table 5.1 multiplier: 2, 1 (nominal: F=8, L1=L2=1024), 0.5, 0.25 or 0.1. The ``mlp``
        uses L1 and L2 of the same row.
    dueling:
        Replace the last linear layer by a :class:`DuelingHead`.
    conv_padding:
        Zero padding of the convolution; 0 (Keras ``"valid"``) reproduces the thesis' 1.35 M
        parameters on 16 x 15.
    """
    obs_shape = tuple(int(n) for n in obs_shape)
    if int(n_actions) < 1:
        raise ValueError(f"n_actions={n_actions!r} must be at least 1")
    kind = check_network_input(kind, obs_shape, conv_padding)
    filters, hidden1, hidden2 = layer_sizes(size)
    if kind == "conv":
        channels, height, width = obs_shape
        flat = filters * _conv_output_size(height, conv_padding) * _conv_output_size(width, conv_padding)
        body = nn.Sequential()
        body.add_module("conv", nn.Conv2d(channels, filters, CONV_KERNEL_SIZE, CONV_STRIDE,
                                          padding=conv_padding))
        body.add_module("conv_elu", nn.ELU())
        body.add_module("flatten", nn.Flatten())
        body.add_module("fc1", nn.Linear(flat, hidden1))
    else:
        body = nn.Sequential()
        body.add_module("fc1", nn.Linear(obs_shape[0], hidden1))
    body.add_module("fc1_elu", nn.ELU())
    body.add_module("fc2", nn.Linear(hidden1, hidden2))
    body.add_module("fc2_elu", nn.ELU())
    head = DuelingHead(hidden2, n_actions) if dueling else nn.Linear(hidden2, n_actions)
    return QNetwork(body, head, kind, obs_shape, n_actions)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


@dataclass(frozen=True)
class LayerInfo:
    """One layer of a Q-network, for tables and diagrams (Fig. 5.25).

    ``in_shape``/``out_shape`` exclude the batch dimension; ``activation`` is the activation that
    follows the layer ("ELU", or ``None`` for the Q output).
    """

    name: str
    kind: str
    in_shape: tuple[int, ...]
    out_shape: tuple[int, ...]
    params: int
    activation: str | None


def describe_network(model: QNetwork) -> list[LayerInfo]:
    """Layers of ``model`` with their shapes and parameter counts, from a dummy forward pass.

    Activations are folded into the layer they follow; the first entry is the input.
    """
    layers: list[LayerInfo] = [LayerInfo("input", "Input", model.obs_shape, model.obs_shape, 0, None)]
    x = torch.zeros((1, *model.obs_shape))
    with torch.no_grad():
        for name, module in model.body.named_children():
            in_shape = tuple(x.shape[1:])
            x = module(x)
            if isinstance(module, nn.ELU):
                prev = layers[-1]
                layers[-1] = LayerInfo(prev.name, prev.kind, prev.in_shape, prev.out_shape,
                                       prev.params, "ELU")
                continue
            layers.append(LayerInfo(name, type(module).__name__, in_shape, tuple(x.shape[1:]),
                                    count_parameters(module), None))
        in_shape = tuple(x.shape[1:])
        q = model.head(x)
    layers.append(LayerInfo("q", "Dueling" if isinstance(model.head, DuelingHead) else "Linear",
                            in_shape, tuple(q.shape[1:]), count_parameters(model.head), None))
    return layers


@torch.no_grad()
def cell_sensitivity(model: nn.Module, obs: torch.Tensor | Sequence, n_draws: int = 4,
                     seed: int = 0) -> torch.Tensor:
    """How much each cell of an image observation can move the Q-values: (H, W) of
    max |Q(obs') - Q(obs)| over ``n_draws`` observations ``obs'`` that differ from ``obs`` only at
    that cell (every channel drawn uniformly in [0, 1]). A cell the network cannot see scores
    exactly 0. All H x W x n_draws perturbed observations go through one forward pass.
    """
    obs = torch.as_tensor(obs, dtype=torch.float32)
    if obs.dim() != 3:
        raise ValueError(f"cell_sensitivity takes one image observation (C, H, W), got shape {tuple(obs.shape)}")
    channels, height, width = obs.shape
    generator = torch.Generator().manual_seed(seed)
    n = height * width
    batch = obs.expand(n_draws, n, channels, height, width).clone()
    cells = torch.arange(n)
    values = torch.rand((n_draws, n, channels), generator=generator)
    batch[:, cells, :, cells // width, cells % width] = values.permute(1, 0, 2)
    # the unperturbed observation rides in the same batch, so that rounding is the same for all
    q = model(torch.cat([batch.reshape(-1, channels, height, width), obs.unsqueeze(0)]))
    return (q[:-1].reshape(n_draws, n, -1) - q[-1]).abs().amax(dim=(0, 2)).reshape(height, width)
