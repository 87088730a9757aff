"""The DP3 model: observation encoder + conditional U-Net, trained and sampled with diffusers' DDIM.

Everything here works in normalised units (see ``normalizer``); ``inference.Policy`` and the trainer
convert. Training noises a whole Tp-step action sequence at a random step of the 100-step schedule and
asks the U-Net for the clean sequence back (``prediction_type='sample'``, as DP3); sampling starts from
Gaussian noise and runs the schedule's 10 DDIM steps.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F  # noqa: N812
from diffusers import DDIMScheduler
from torch import nn

from affordgen_ops.policy.config import PolicyConfig
from affordgen_ops.policy.encoder import ObservationEncoder
from affordgen_ops.policy.unet import ConditionalUnet1D


def make_noise_scheduler(config: PolicyConfig) -> DDIMScheduler:
    """DP3's DDIM: 100 training steps, squaredcos_cap_v2 betas, clipped samples, predicting the sample."""
    return DDIMScheduler(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        set_alpha_to_one=True,
        steps_offset=0,
        prediction_type=config.prediction_type,
    )


class DP3Model(nn.Module):
    """Encoder and denoiser of one DP3 policy; the config fixes every shape."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        if config.state_dim < 1 or config.action_dim < 1:
            raise ValueError("the config needs the dataset's state_dim and action_dim (PolicyConfig.with_shapes)")
        self.config = config
        self.encoder = ObservationEncoder(config.state_dim, config.point_channels, config.point_feature_dim,
                                          config.state_feature_dim)
        self.denoiser = ConditionalUnet1D(
            action_dim=config.action_dim,
            global_cond_dim=config.n_obs_steps * self.encoder.step_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
            step_embed_dim=config.diffusion_step_embed_dim,
        )

    def condition(self, point_cloud: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """(B, To, N, 3), (B, To, D) normalised -> (B, To x 128) global condition."""
        return self.encoder(point_cloud, state)

    def loss(self, scheduler: DDIMScheduler, point_cloud: torch.Tensor, state: torch.Tensor, action: torch.Tensor,
             generator: torch.Generator) -> torch.Tensor:
        """Denoising loss of one normalised batch; the noise and diffusion steps come from ``generator``."""
        cond = self.condition(point_cloud, state)
        noise = torch.randn(action.shape, generator=generator).to(action.device)
        steps = torch.randint(0, scheduler.config.num_train_timesteps, (action.shape[0],),
                              generator=generator).to(action.device)
        noisy = scheduler.add_noise(action, noise, steps)
        predicted = self.denoiser(noisy, steps, cond)
        target = action if scheduler.config.prediction_type == "sample" else noise
        return F.mse_loss(predicted, target)

    @torch.no_grad()
    def sample(self, scheduler: DDIMScheduler, point_cloud: torch.Tensor, state: torch.Tensor,
               generator: torch.Generator | None = None, run: Callable | None = None) -> torch.Tensor:
        """A normalised (B, Tp, A) action sequence for normalised observations, by DDIM.

        ``run`` replaces ``self.denoiser.run`` (inference passes a traced copy of it).
        """
        return self.sample_from_condition(scheduler, self.condition(point_cloud, state), generator, run)

    @torch.no_grad()
    def sample_from_condition(self, scheduler: DDIMScheduler, cond: torch.Tensor,
                              generator: torch.Generator | None = None, run: Callable | None = None) -> torch.Tensor:
        """``sample`` from an already encoded observation window (B, To x 128)."""
        run = run or self.denoiser.run
        batch = cond.shape[0]
        shape = (batch, self.config.horizon, self.config.action_dim)
        trajectory = torch.randn(shape, generator=generator).to(cond.device)
        scheduler.set_timesteps(self.config.num_inference_steps)
        steps = scheduler.timesteps.to(cond.device)
        # every step's FiLM modulations at once: row k * batch + b is step k of sample b
        all_films = self.denoiser.modulations(steps.repeat_interleave(batch), cond.repeat(len(steps), 1))
        for k, t in enumerate(scheduler.timesteps):
            films = [(scale[k * batch:(k + 1) * batch], bias[k * batch:(k + 1) * batch]) for scale, bias in all_films]
            output = run(trajectory, films)
            trajectory = scheduler.step(output, t, trajectory).prev_sample
        return trajectory


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
