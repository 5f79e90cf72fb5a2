"""The DQN gradient step of a plain Q-network, written out layer by layer (SPEC §4, eq. 3.16).

:class:`FusedQUpdate` computes exactly what ``DQNAgent``'s autograd step computes, the Huber
loss of Q(s, a) against the TD target and one Adam step, for the networks of
:func:`etnapatrol.learning.networks.build_q_network` without a dueling head (``conv`` and ``mlp``: an
optional 5x5 convolution, linear layers, ELU after every layer but the last). Written out, the
step can do what autograd cannot:

- **One forward for s and s'.** The Double-DQN target needs the online network on s' (to pick
  a*), the loss needs it on s: both halves go through each layer as one matrix product of
  2B rows, and the backward pass runs over the B rows of s only. (With autograd, a joint
  forward costs a backward over 2B rows and gains nothing.)
- **No graph.** Activations are kept by hand for the rows that need them; the backward is the
  chain rule of each layer (``dW = g^T h``, ``db = sum g``, ``g <- g W``, ELU' = 1 where the
  output is positive, else output + 1); gradients land in preallocated tensors that Adam reads.
- **ELU in place** on each fresh layer output (torch's own ELU, so that the values are those of
  ``nn.ELU`` bit for bit: an ELU from the vectorised ``exp``, 3 to 6% faster here, changed the
  rounding enough to turn one CartPole seed from 500 to 140, see benchmarks/cartpole.py).
- **bf16** (``dtype=torch.bfloat16``): the linear layers' products run on bfloat16 copies of
  their weights, made once per step (AMX on this CPU); the small convolution stays float32
  (oneDNN's bfloat16 convolution of this size is slower than its float32 one); the loss, the
  gradients, Adam and the weights stay float32.

The step equals the autograd one to float32 rounding (tests compare both, and both against
Stable-Baselines3's DQN update). Networks of another shape (a dueling head, a custom model) are
not supported: :meth:`FusedQUpdate.supports` says so and the agent keeps autograd for them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .networks import QNetwork

__all__ = ["FusedQUpdate", "td_target"]


def td_target(rewards: torch.Tensor, discounts: torch.Tensor, q_next_target: torch.Tensor,
              q_next_online: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + gamma^k Q(s', a*; theta^-): a* = argmax of ``q_next_online`` per sample (Double
    DQN, eq. 3.17; a peer bug takes one argmax for the batch), or the max of the target values
    when it is None (eq. 3.13). ``discounts`` is 0 where the episode terminated."""
    if q_next_online is not None:
        best = q_next_online.argmax(dim=1, keepdim=True)
        q_next = q_next_target.gather(1, best).squeeze(1)
    else:
        q_next = q_next_target.max(dim=1).values
    return rewards + discounts * q_next


@dataclass
class _Layer:
    module: nn.Linear | nn.Conv2d
    elu: bool = False  # an ELU follows
    flatten: bool = False  # a Flatten follows (after the ELU)


def _layers(network: nn.Module) -> list[_Layer] | None:
    """The network as [conv?] + linear layers, or None when it has another shape."""
    if not isinstance(network, QNetwork) or not isinstance(network.head, nn.Linear):
        return None
    layers: list[_Layer] = []
    for module in network.body.children():
        if isinstance(module, nn.Conv2d):
            if layers or module.groups != 1 or tuple(module.dilation) != (1, 1) or \
                    module.padding_mode != "zeros" or module.bias is None or \
                    not isinstance(module.padding, tuple):
                return None
            layers.append(_Layer(module))
        elif isinstance(module, nn.Linear):
            if module.bias is None or (layers and isinstance(layers[-1].module, nn.Conv2d)
                                       and not layers[-1].flatten):
                return None
            layers.append(_Layer(module))
        elif isinstance(module, nn.ELU):
            if not layers or layers[-1].elu or layers[-1].flatten or module.alpha != 1.0:
                return None
            layers[-1].elu = True
        elif isinstance(module, nn.Flatten):
            if not layers or not isinstance(layers[-1].module, nn.Conv2d) or module.start_dim != 1 \
                    or module.end_dim != -1:
                return None
            layers[-1].flatten = True
        else:
            return None
    if not layers or not all(layer.elu for layer in layers):
        return None
    return layers + [_Layer(network.head)]


def _elu(z: torch.Tensor) -> torch.Tensor:
    """ELU (alpha 1) of a fresh tensor ``z``, in place."""
    return F.elu(z, inplace=True)


def _elu_grad_(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """grad * ELU'(x), from the ELU's output: 1 where out > 0, else out + 1 (= exp(x))."""
    return grad.mul_(torch.clamp(out, max=0.0).add_(1.0))


class FusedQUpdate:
    """Loss, gradients and Adam step of a plain Q-network, without autograd (module docstring).

    Parameters
    ----------
    network:
        The online :class:`~etnapatrol.learning.networks.QNetwork`; see :meth:`supports`.
    optimizer:
        Its optimizer (Adam); :meth:`step` sets ``p.grad`` and calls ``optimizer.step()``.
    dtype:
        ``torch.float32``, or ``torch.bfloat16`` for products on bfloat16 weight copies.
    """

    def __init__(self, network: QNetwork, optimizer: torch.optim.Optimizer,
                 dtype: torch.dtype = torch.float32) -> None:
        layers = _layers(network)
        if layers is None:
            raise ValueError("FusedQUpdate supports the conv and mlp networks of build_q_network "
                             "without a dueling head; use the autograd step for this network")
        if dtype not in (torch.float32, torch.bfloat16):
            raise ValueError(f"dtype={dtype} is not supported; use torch.float32 or torch.bfloat16")
        self.network, self.optimizer, self.dtype = network, optimizer, dtype
        self.layers = layers
        self.params = [p for layer in layers for p in (layer.module.weight, layer.module.bias)]
        self.grads = [torch.zeros_like(p) for p in self.params]
        # bfloat16 copies of the linear layers' weights (bf16 mode), refreshed at every step
        self._low_index = [k for k, p in enumerate(self.params) if dtype != torch.float32 and
                           isinstance(self.layers[k // 2].module, nn.Linear)]
        self._low = [torch.empty_like(self.params[k], dtype=dtype) for k in self._low_index]

    @staticmethod
    def supports(network: nn.Module) -> bool:
        """Whether ``network`` has the shape this step is written for."""
        return _layers(network) is not None

    # ------------------------------------------------------------------ passes
    def _weights(self) -> list[torch.Tensor]:
        if not self._low:
            return self.params
        torch._foreach_copy_(self._low, [self.params[k].detach() for k in self._low_index])
        weights = list(self.params)
        for k, low in zip(self._low_index, self._low):
            weights[k] = low
        return weights

    def _forward(self, x: torch.Tensor, weights: list[torch.Tensor], keep: int
                 ) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor]]:
        """Q-values of every row of ``x``; the inputs and (activated) outputs of each layer for
        the first ``keep`` rows."""
        inputs, outputs = [], []
        h = x
        for i, layer in enumerate(self.layers):
            weight, bias = weights[2 * i], weights[2 * i + 1]
            h = h.to(weight.dtype)
            inputs.append(h[:keep])
            if isinstance(layer.module, nn.Conv2d):
                m = layer.module
                z = F.conv2d(h, weight, bias, m.stride, m.padding)
            else:
                z = torch.addmm(bias, h, weight.t())
            if layer.elu:
                z = _elu(z)
            outputs.append(z[:keep])
            h = z.flatten(1) if layer.flatten else z
        return h, inputs, outputs

    def _backward(self, grad: torch.Tensor, weights: list[torch.Tensor],
                  inputs: list[torch.Tensor], outputs: list[torch.Tensor]) -> None:
        """Parameter gradients into ``self.grads`` from dL/dQ (``grad``, rows of ``inputs``)."""
        for i in range(len(self.layers) - 1, -1, -1):
            layer = self.layers[i]
            weight, grad_w, grad_b = weights[2 * i], self.grads[2 * i], self.grads[2 * i + 1]
            if layer.flatten:
                grad = grad.view(outputs[i].shape)
            grad = grad.to(outputs[i].dtype)
            if layer.elu:
                grad = _elu_grad_(grad, outputs[i])
            if isinstance(layer.module, nn.Conv2d):
                m = layer.module
                _, gw, gb = torch.ops.aten.convolution_backward(
                    grad, inputs[i], weight, [weight.shape[0]], list(m.stride), list(m.padding),
                    [1, 1], False, [0, 0], 1, [False, True, True])
                grad_w.copy_(gw)
                grad_b.copy_(gb)
                continue  # the first layer: no gradient for the observations
            if grad_w.dtype == grad.dtype:
                torch.mm(grad.t(), inputs[i], out=grad_w)
                torch.sum(grad, 0, out=grad_b)
            else:
                grad_w.copy_(torch.mm(grad.t(), inputs[i]))
                grad_b.copy_(grad.sum(0, dtype=torch.float32))
            if i > 0:
                grad = torch.mm(grad, weight)

    # -------------------------------------------------------------------- step
    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values of a float32 batch through the float32 weights (acting: no module calls)."""
        with torch.no_grad():
            return self._forward(obs, self.params, 0)[0]

    def step(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
             discounts: torch.Tensor, next_obs: torch.Tensor | None, q_next_target: torch.Tensor,
             *, double: bool, huber_delta: float, weights: torch.Tensor | None = None,
             max_grad_norm: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One Adam step on the batch; returns (loss, TD errors q - y), both detached.

        ``q_next_target`` is Q(s', . ; theta^-) (B, n_actions). With ``double``, a* is the online
        argmax on ``next_obs`` (eq. 3.17), else the max of the target values (eq. 3.13).
        ``weights``: importance weights of prioritized replay (loss = mean(w * Huber)).
        """
        batch = obs.shape[0]
        with torch.no_grad():
            low = self._weights()
            x = torch.cat([obs, next_obs]) if double else obs
            q_all, inputs, outputs = self._forward(x, low, batch)
            q_all = q_all.float()
            target = td_target(rewards, discounts, q_next_target, q_all[batch:] if double else None)
            index = actions.unsqueeze(1)
            q = q_all[:batch].gather(1, index).squeeze(1)
            error = q - target
            elementwise = F.huber_loss(q, target, reduction="none", delta=huber_delta)
            slope = error.clamp(-huber_delta, huber_delta)  # dHuber/dq
            if weights is not None:
                loss = (weights * elementwise).mean()
                slope = slope * weights
            else:
                loss = elementwise.mean()
            grad_q = torch.zeros_like(q_all[:batch]).scatter_(1, index, slope.div_(batch).unsqueeze(1))
            self._backward(grad_q, low, inputs, outputs)
        for param, grad in zip(self.params, self.grads):
            param.grad = grad
        if max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.params, max_grad_norm)
        self.optimizer.step()
        return loss, error
