"""Q-networks: thesis Fig. 5.25 / Table 5.1 shapes and parameter counts, hand-computed."""

import pytest
import torch
from torch import nn

from etnapatrol.learning.networks import (
    DuelingHead, NETWORK_SIZES, build_q_network, count_parameters, describe_network,
)

torch.set_num_threads(1)

ETNA_RGB = (3, 16, 15)


def test_thesis_network_has_1_35m_parameters():
    # conv 3*8*25+8, fc1 (8*6*6)*1024+1024, fc2 1024*1024+1024, q 1024*8+8 ("valid" padding)
    expected = (3 * 8 * 25 + 8) + (288 * 1024 + 1024) + (1024 * 1024 + 1024) + (1024 * 8 + 8)
    net = build_q_network("conv", ETNA_RGB, 8, size=1.0)
    assert count_parameters(net) == expected == 1_354_344


@pytest.mark.parametrize("size", sorted(NETWORK_SIZES))
def test_table_5_1_sizes(size):
    filters, hidden1, hidden2 = NETWORK_SIZES[size]
    net = build_q_network("conv", ETNA_RGB, 8, size=size)
    assert net.body.conv.out_channels == filters
    assert net.body.conv.kernel_size == (5, 5) and net.body.conv.stride == (2, 2)
    assert net.body.fc1.in_features == filters * 6 * 6
    assert net.body.fc1.out_features == hidden1 and net.body.fc2.out_features == hidden2
    assert net(torch.zeros(4, *ETNA_RGB)).shape == (4, 8)


def test_table_5_1_values():
    assert NETWORK_SIZES == {2.0: (16, 2048, 2048), 1.0: (8, 1024, 1024), 0.5: (4, 512, 512),
                             0.25: (2, 256, 256), 0.1: (1, 128, 128)}


def test_activations_are_elu_and_q_output_is_linear():
    net = build_q_network("conv", ETNA_RGB, 8)
    kinds = [type(m).__name__ for m in net.body]
    assert kinds == ["Conv2d", "ELU", "Flatten", "Linear", "ELU", "Linear", "ELU"]
    assert isinstance(net.head, nn.Linear)
    # peer bug: a ReLU on the Q output makes negative Q-values (every patrol reward can be < 0)
    # unreachable. With a negative bias and zero weights, the output must be that bias.
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.fill_(-3.0)
    assert torch.all(net(torch.rand(5, *ETNA_RGB)) == -3.0)


def test_mlp_for_position_state():
    net = build_q_network("mlp", (2,), 8, size=0.25)
    assert [type(m).__name__ for m in net.body] == ["Linear", "ELU", "Linear", "ELU"]
    assert net.body.fc1.in_features == 2 and net.body.fc1.out_features == 256
    assert count_parameters(net) == (2 * 256 + 256) + (256 * 256 + 256) + (256 * 8 + 8)


def test_auto_picks_kind_from_observation_rank():
    assert build_q_network("auto", ETNA_RGB, 8).kind == "conv"
    assert build_q_network("auto", (4,), 2, size=0.1).kind == "mlp"


def test_dueling_head_is_value_plus_centred_advantage():
    head = DuelingHead(2, 3)
    with torch.no_grad():
        head.value.weight.copy_(torch.tensor([[1.0, 0.0]]))
        head.value.bias.fill_(0.5)
        head.advantage.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]))
        head.advantage.bias.zero_()
    features = torch.tensor([[2.0, 4.0]])
    # V = 2.5, A = (2, 4, 0), mean(A) = 2 -> Q = 2.5 + (0, 2, -2)
    assert torch.allclose(head(features), torch.tensor([[2.5, 4.5, 0.5]]))
    net = build_q_network("conv", ETNA_RGB, 8, dueling=True)
    assert isinstance(net.head, DuelingHead) and net(torch.zeros(2, *ETNA_RGB)).shape == (2, 8)


def test_describe_network_shapes_and_parameters():
    net = build_q_network("conv", ETNA_RGB, 8)
    layers = describe_network(net)
    assert [layer.name for layer in layers] == ["input", "conv", "flatten", "fc1", "fc2", "q"]
    shapes = {layer.name: layer.out_shape for layer in layers}
    assert shapes == {"input": ETNA_RGB, "conv": (8, 6, 6), "flatten": (288,), "fc1": (1024,),
                      "fc2": (1024,), "q": (8,)}
    assert [layer.activation for layer in layers] == [None, "ELU", None, "ELU", "ELU", None]
    assert sum(layer.params for layer in layers) == count_parameters(net)


def test_same_padding_option_documented_count():
    net = build_q_network("conv", ETNA_RGB, 8, conv_padding=2)
    assert describe_network(net)[1].out_shape == (8, 8, 8)
    assert count_parameters(net) == 608 + (512 * 1024 + 1024) + (1024 * 1024 + 1024) + 8200


@pytest.mark.parametrize("kind, shape, words", [
    ("conv", (4,), "network='conv' takes image"),
    ("mlp", ETNA_RGB, "network='mlp' takes vector"),
    ("conv", (3, 4, 4), "at least 5x5"),
    ("auto", (2, 3), "fits neither"),
    ("lstm", (4,), "unknown"),
])
def test_unusable_observation_raises_clear_error(kind, shape, words):
    with pytest.raises(ValueError, match=words):
        build_q_network(kind, shape, 8)


def test_unknown_size_lists_table_sizes():
    with pytest.raises(ValueError, match="Table 5.1"):
        build_q_network("conv", ETNA_RGB, 8, size=3.0)


# ------------------------------------------------------------- which cells reach Q (blind row)
@pytest.mark.parametrize("obs, padding, blind_rows", [
    ("rgb", 0, [15]),      # the thesis' geometry on Etna: row 15 never reaches Q (a finding)
    ("rgb", 2, []),        # padded: every cell reaches Q
    ("channels", 2, []),
    ("ego", 0, []),        # 31 x 29: odd sizes are covered whole by the unpadded convolution
    ("ego", 2, []),
])
def test_every_cell_reaches_q_or_the_blind_row_is_found(obs, padding, blind_rows):
    from etnapatrol import PatrolEnv
    from etnapatrol.learning.networks import build_q_network, cell_sensitivity

    env = PatrolEnv(map="etna", obs=obs)
    observation, _ = env.reset(seed=3)
    torch.manual_seed(0)
    net = build_q_network("conv", observation.shape, 8, size=0.5, conv_padding=padding)
    sensitivity = cell_sensitivity(net, observation)
    blind = sorted({int(r) for r in torch.nonzero(sensitivity == 0)[:, 0]})
    assert blind == blind_rows
    if blind_rows:
        assert (sensitivity[blind_rows] == 0).all() and (sensitivity[14] > 0).all()
    else:
        assert (sensitivity > 0).all()


def test_every_preset_network_sees_every_cell_it_is_given():
    """For every preset's own observation: the networks it builds see every cell, except the
    thesis presets on 16-row maps, whose blind last row is the thesis' (kept on purpose)."""
    from etnapatrol.learning.agent import DQNAgent
    from etnapatrol.learning.config import PRESETS
    from etnapatrol.learning.networks import cell_sensitivity
    from etnapatrol.runs.config import RunConfig

    for preset in PRESETS:
        config = RunConfig.create(map="etna", preset=preset, budget="smoke")
        env = config.make_env()
        observation, _ = env.reset(seed=1)
        agent = DQNAgent(env, config.agent_config(), seed=0)
        if observation.ndim != 3:
            continue
        sensitivity = cell_sensitivity(agent.q_net, observation)
        blind_rows = sorted({int(r) for r in torch.nonzero(sensitivity == 0)[:, 0]})
        expected = [15] if config.agent.conv_padding == 0 and observation.shape[1] == 16 else []
        assert blind_rows == expected, preset
