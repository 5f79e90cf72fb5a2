"""The benchmarks' helpers run and count what they say (the timings themselves are not tested)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_gemm_prints_a_rate_a_shape(capsys):
    assert _bench("bench_gemm").main(["--threads", "1", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    for name in _bench("bench_gemm").SHAPES:
        assert name in out


def test_a_gradient_steps_flops_are_its_matmuls_and_convolution():
    """Double DQN, batch 64 on the patrol network: a forward of 128 rows, the weight gradients of
    64 and the input gradients of every layer but the first (the convolution's is not needed)."""
    obs = (5, 31, 29)
    flops = _bench("bench_stacked").step_flops(obs)
    conv_out, dense = 4 * 14 * 13, [(728, 512), (512, 512), (512, 8)]
    conv = 2 * conv_out * 5 * 5 * 5  # multiply-adds of one row through the 5 x 5 convolution, x2
    forward = 128 * (conv + sum(2 * i * o for i, o in dense))
    weights = 64 * (conv + sum(2 * i * o for i, o in dense))
    inputs = 64 * sum(2 * i * o for i, o in dense)  # fc1's input gradient feeds the convolution's
    assert flops == forward + weights + inputs


def test_bench_planners_prints_a_row_a_policy(capsys):
    bench = _bench("bench_planners")
    assert bench.main(["--episodes", "1", "--horizons", "3", "--max-steps", "20"]) == 0
    out = capsys.readouterr().out
    for name in bench.policies((3,)):
        assert name in out
    assert "rollout, horizon 3" in out and "lookahead 3, Q = 0" in out
    assert "policy search, one candidate's flight" in out
