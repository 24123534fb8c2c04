"""Training-time augmentation that models what changes between two sittings of one person: the
armband lands a few degrees round from last time, each electrode's contact gain differs, the
baseline noise and the mains pick-up are new. The simulator draws exactly these per session
(emg-io ``sim``: rotation 4 degrees RMS, contact gain lognormal 0.08, noise lognormal 0.2, mains
4-30 uV times lognormal 0.4 per channel), and a real armband does the same; a network that has
only seen one sitting learns that sitting's noise and mains and loses a fifth of its accuracy on
the next one.

Applied to a batch of raw windows ``[B, T, C]`` in mV; every draw is per window.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class SessionAugment:
    #: Armband rotation, RMS in electrode spacings (0.1 = 4.5 degrees with 8 electrodes). The
    #: signal between two electrodes is interpolated linearly; electrodes go round the forearm,
    #: so the last neighbours the first.
    rotation_sd: float = 0.12
    #: Per-electrode contact gain, lognormal sigma; and one gain for the whole window.
    channel_gain_sd: float = 0.1
    global_gain_sd: float = 0.1
    #: Added baseline noise, up to this RMS in mV (uniform per window, per channel).
    noise_mv: float = 0.006
    #: Added mains pick-up, up to this amplitude in mV per channel (random phase), at 50 or 60 Hz.
    mains_mv: float = 0.03
    sample_rate_hz: float = 2000.0
    #: Probability that a window is augmented at all (the rest are seen as recorded).
    p: float = 0.8

    def __call__(self, x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        b, t, c = x.shape
        on = (torch.rand(b, generator=gen) < self.p).to(x.dtype)[:, None, None]
        y = x
        if self.rotation_sd > 0 and c > 1:
            shift = torch.randn(b, generator=gen) * self.rotation_sd
            k = torch.floor(shift)
            f = (shift - k).to(x.dtype)[:, None, None]
            idx = (torch.arange(c)[None, :] + k.long()[:, None]) % c
            lo = torch.gather(y, 2, idx[:, None, :].expand(b, t, c))
            hi = torch.gather(y, 2, ((idx + 1) % c)[:, None, :].expand(b, t, c))
            y = (1 - f) * lo + f * hi
        gain = torch.exp(torch.randn(b, 1, c, generator=gen) * self.channel_gain_sd + torch.randn(b, 1, 1, generator=gen) * self.global_gain_sd)
        y = y * gain.to(x.dtype)
        if self.noise_mv > 0:
            sd = torch.rand(b, 1, c, generator=gen) * self.noise_mv
            y = y + torch.randn(b, t, c, generator=gen) * sd
        if self.mains_mv > 0:
            hz = torch.where(torch.rand(b, 1, 1, generator=gen) < 0.5, 50.0, 60.0)
            amp = torch.rand(b, 1, c, generator=gen) * self.mains_mv
            phase = torch.rand(b, 1, c, generator=gen) * (2 * math.pi)
            time = torch.arange(t, dtype=torch.float32)[None, :, None] / self.sample_rate_hz
            y = y + amp * torch.sin(2 * math.pi * hz * time + phase)
        return on * y.to(x.dtype) + (1 - on) * x
