"""The DP3 model's parts: encoder, U-Net, DDIM sampling, normaliser, EMA and learning-rate schedule."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.ema import WeightAverage, ema_decay
from affordgen_ops.policy.encoder import PointCloudEncoder
from affordgen_ops.policy.errors import CheckpointError, PolicyConfigError
from affordgen_ops.policy.model import DP3Model, make_noise_scheduler, parameter_count
from affordgen_ops.policy.normalizer import LimitsNormalizer
from affordgen_ops.policy.train import BatchSchedule, lr_at, total_steps
from affordgen_ops.policy.unet import MatmulConv1d, MatmulConvTranspose1d


def tiny(**overrides) -> PolicyConfig:
    values = {"down_dims": (16, 32, 64), "device": "cpu", **overrides}
    return PolicyConfig.from_preset("cpu", **values).with_shapes(9, 8, 64, None)


@pytest.mark.parametrize(("channels", "out", "length", "kernel", "stride"),
                         [(8, 16, 16, 5, 1), (64, 64, 4, 5, 1), (32, 8, 8, 1, 1), (16, 16, 16, 3, 2)])
def test_matmul_conv_is_conv1d(channels, out, length, kernel, stride):
    torch.manual_seed(0)
    conv = MatmulConv1d(channels, out, kernel, stride=stride)
    x = torch.randn(3, channels, length)
    expected = F.conv1d(x, conv.weight, conv.bias, stride=stride, padding=kernel // 2)
    assert conv(x).shape == expected.shape and torch.allclose(conv(x), expected, atol=1e-5)


@pytest.mark.parametrize(("channels", "out", "length"), [(16, 16, 4), (8, 24, 8)])
def test_matmul_transposed_conv_is_conv_transpose1d(channels, out, length):
    torch.manual_seed(0)
    conv = MatmulConvTranspose1d(channels, out, 4, stride=2, padding=1)
    x = torch.randn(2, channels, length)
    expected = F.conv_transpose1d(x, conv.weight, conv.bias, stride=2, padding=1)
    assert conv(x).shape == expected.shape == (2, out, 2 * length)
    assert torch.allclose(conv(x), expected, atol=1e-5)


def test_point_encoder_is_dp3s_and_ignores_point_order():
    encoder = PointCloudEncoder()
    layers = [type(m).__name__ for m in encoder.per_point]
    assert layers == ["Linear", "LayerNorm", "ReLU"] * 3
    assert [m.out_features for m in encoder.per_point if isinstance(m, torch.nn.Linear)] == [64, 128, 256]
    assert encoder.projection[0].in_features == 256 and encoder.projection[0].out_features == 64
    points = torch.randn(2, 100, 3)
    shuffled = points[:, torch.randperm(100)]
    assert torch.allclose(encoder(points), encoder(shuffled), atol=1e-6)


def test_model_shapes_and_global_condition():
    config = tiny()
    model = DP3Model(config)
    cloud, state = torch.randn(4, 2, 64, 3), torch.randn(4, 2, 9)
    assert model.condition(cloud, state).shape == (4, 2 * 128)
    scheduler = make_noise_scheduler(config)
    out = model.sample(scheduler, cloud, state, torch.Generator().manual_seed(0))
    assert out.shape == (4, 16, 8)
    assert scheduler.config.beta_schedule == "squaredcos_cap_v2" and scheduler.config.clip_sample
    assert scheduler.config.prediction_type == "sample" and len(scheduler.timesteps) == 10


def test_batched_film_sampling_equals_step_by_step_denoising():
    """The sampler's all-steps-at-once modulations give what calling the U-Net per step gives."""
    config = tiny()
    torch.manual_seed(1)
    model = DP3Model(config).eval()
    scheduler = make_noise_scheduler(config)
    cloud, state = torch.randn(2, 2, 64, 3), torch.randn(2, 2, 9)
    fast = model.sample(scheduler, cloud, state, torch.Generator().manual_seed(3))
    cond = model.condition(cloud, state)
    x = torch.randn((2, 16, 8), generator=torch.Generator().manual_seed(3))
    scheduler.set_timesteps(10)
    with torch.no_grad():
        for t in scheduler.timesteps:
            x = scheduler.step(model.denoiser(x, t.reshape(1), cond), t, x).prev_sample
    assert torch.allclose(fast, x, atol=1e-5)


def test_presets():
    cpu = PolicyConfig.from_preset("cpu")
    full = PolicyConfig.from_preset("full")
    assert cpu.down_dims == (64, 128, 256) and full.down_dims == (512, 1024, 2048)
    assert full.batch_size == 512 and cpu.batch_size < full.batch_size
    assert (cpu.n_obs_steps, cpu.horizon, cpu.n_action_steps) == (2, 16, 6)
    shoe = PolicyConfig.from_preset("cpu", task="shoe-organize")
    assert shoe.n_action_steps == 16 and shoe.executed_steps == 15  # pred[1:17] of 16, as DP3 slices
    assert (cpu.num_train_timesteps, cpu.num_inference_steps) == (100, 10)
    assert (cpu.lr, cpu.betas, cpu.weight_decay, cpu.warmup_steps, cpu.ema_power) == (
        1e-4, (0.95, 0.999), 1e-6, 500, 0.75)
    assert 4e6 < parameter_count(DP3Model(cpu.with_shapes(9, 8, 1024, None))) < 7e6
    with pytest.raises(PolicyConfigError, match="unknown policy preset"):
        PolicyConfig.from_preset("huge")
    with pytest.raises(PolicyConfigError, match="n_action_steps 17"):
        PolicyConfig.from_preset("cpu", n_action_steps=17)


def test_normaliser_limits_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    action = rng.uniform(-3, 5, size=(200, 8)).astype(np.float32)
    action[:, 7] = 1.0  # a dimension that never varies
    state = rng.normal(size=(200, 9)).astype(np.float32)
    cloud = rng.uniform(0, 2, size=(200, 32, 3)).astype(np.float32)
    norm = LimitsNormalizer.fit(action, state, cloud)
    scaled = norm.normalize("action", action)
    assert np.allclose(scaled[:, :7].min(0), -1, atol=1e-5) and np.allclose(scaled[:, :7].max(0), 1, atol=1e-5)
    assert np.allclose(scaled[:, 7], 0)
    assert np.allclose(norm.unnormalize("action", scaled), action, atol=1e-5)
    norm.save(tmp_path / "normalizer.json")
    again = LimitsNormalizer.load(tmp_path / "normalizer.json")
    tensor = torch.from_numpy(cloud)
    assert torch.allclose(again.normalize("point_cloud", tensor), norm.normalize("point_cloud", tensor))
    with pytest.raises(CheckpointError, match="normaliser missing"):
        LimitsNormalizer.load(tmp_path / "absent.json")


def test_ema_follows_dp3s_decay():
    assert ema_decay(1) == 0.0
    assert ema_decay(2) == pytest.approx(1 - 2 ** -0.75)
    assert ema_decay(10**9) == 0.9999
    model = torch.nn.Linear(2, 1)
    ema = WeightAverage(model)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)  # decay 0 at the first step: the average is the weights
    assert torch.equal(ema.shadow["weight"], model.weight)
    with torch.no_grad():
        model.weight.fill_(3.0)
    ema.update(model)
    decay = ema_decay(2)
    assert torch.allclose(ema.shadow["weight"], torch.full((1, 2), decay * 1.0 + (1 - decay) * 3.0))


def test_learning_rate_warms_up_then_decays_by_cosine():
    config = tiny()
    rates = lr_at(config, 200)  # shorter than ten warm-ups: warm-up cut to a tenth of the run
    assert config.warmup_for(200) == 20 and config.warmup_for(10_000) == 500
    assert rates[0] == 0.0 and rates[20] == pytest.approx(1e-4)
    assert all(a < b for a, b in itertools.pairwise(rates[:21]))
    assert all(a >= b for a, b in itertools.pairwise(rates[20:])) and rates[-1] < 1e-6


def test_epochs_count_full_batches_and_every_window_is_drawn_once_per_epoch():
    config = tiny(epochs=2, batch_size=8)
    assert total_steps(config, 100) == 2 * 12  # 12 full batches of 8 in 100 windows; the rest is dropped
    schedule = BatchSchedule(100, 8, seed=0)
    epoch = np.concatenate([schedule.indices(k) for k in range(12)])
    assert len(np.unique(epoch)) == 96
    again = BatchSchedule(100, 8, seed=0)
    assert np.array_equal(again.indices(13), schedule.indices(13))  # a step's batch depends on (seed, step) only
