"""The crossmodal generator: audio encoder, 1D U-Net, style table, mixture decoder (SPEC 3).

Blocks carry stable names so strategies can address them: ``encoder``, ``unet``, ``style``,
``cluster``, ``decoder.0`` … ``decoder.3`` (grouped, one group per pose mode) and ``output``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from personalize.model.config import ModelConfig


def _norm(channels: int, groups: int = 8) -> nn.GroupNorm:
    # GroupNorm is per-sample, so distributed and single-process training agree exactly.
    g = groups if channels % groups == 0 else 1
    return nn.GroupNorm(g, channels)


class ConvBlock1d(nn.Module):
    """Conv1d → GroupNorm → LeakyReLU, optionally strided or grouped."""

    def __init__(
        self, c_in: int, c_out: int, *, stride: int = 1, groups: int = 1, norm_groups: int = 8
    ):
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, 3, stride=stride, padding=1, groups=groups)
        self.norm = _norm(c_out, max(groups, norm_groups) if groups > 1 else norm_groups)
        self.act = nn.LeakyReLU(0.2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))


class AudioEncoder(nn.Module):
    """2D conv blocks over the (time, mel) image, pooled onto the pose time axis."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        blocks, c_in = [], 1
        for c in config.audio_channels:
            blocks += [
                nn.Conv2d(c_in, c, 3, stride=2, padding=1),
                _norm(c),
                nn.LeakyReLU(0.2),
            ]
            c_in = c
        self.blocks = nn.Sequential(*blocks)
        mel_out = config.n_mels
        for _ in config.audio_channels:
            mel_out = (mel_out + 1) // 2
        self.project = nn.Conv1d(c_in * mel_out, config.hidden, 3, padding=1)
        self.window = config.window

    def forward(self, audio: torch.Tensor, frames: int | None = None) -> torch.Tensor:
        """``(B, T_a, n_mels)`` features → ``(B, hidden, frames)``."""
        x = self.blocks(audio.unsqueeze(1))  # (B, C, T', M')
        b, c, t, m = x.shape
        x = x.permute(0, 1, 3, 2).reshape(b, c * m, t)
        x = F.interpolate(x, size=frames or self.window, mode="linear", align_corners=False)
        return F.leaky_relu(self.project(x), 0.2)


class UNet1d(nn.Module):
    """A 1D U-Net over time with ``levels`` strided down blocks and matching up blocks."""

    def __init__(self, channels: int, levels: int):
        super().__init__()
        self.down = nn.ModuleList(ConvBlock1d(channels, channels, stride=2) for _ in range(levels))
        self.up = nn.ModuleList(ConvBlock1d(2 * channels, channels) for _ in range(levels))
        self.inner = ConvBlock1d(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for block in self.down:
            skips.append(x)
            x = block(x)
        x = self.inner(x)
        for block, skip in zip(self.up, reversed(skips), strict=True):
            x = F.interpolate(x, size=skip.shape[-1], mode="linear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        return x


@dataclass
class Context:
    """What the decoder needs besides its own input: the shared features and mode logits."""

    features: torch.Tensor
    """``(B, hidden, T)`` U-Net output with style (and text/noise) already mixed in."""
    mode_logits: torch.Tensor
    """``(B, M, T)`` cluster-classifier logits over pose modes."""


class Generator(nn.Module):
    """Speech (+ speaker style, optional text and noise) → z-normalized 96-d pose sequences.

    The decoder is a mixture of M grouped sub-generators whose outputs are weighted per frame
    by the cluster classifier's mode probabilities (Mix-StAGE).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        h, m, g = config.hidden, config.num_modes, config.decoder_channels
        self.encoder = AudioEncoder(config)
        self.style = nn.Embedding(config.num_speakers, config.style_dim)
        nn.init.normal_(self.style.weight, std=0.1)
        # Per-speaker latent added to the noise input: zero unless a strategy (MineGAN) sets
        # the speaker's mined latent, so that deterministic generation keeps its effect.
        self.latent = nn.Embedding(config.num_speakers, max(config.noise_dim, 1))
        nn.init.zeros_(self.latent.weight)
        self.latent.weight.requires_grad_(False)
        extra = config.style_dim + config.noise_dim
        self.text_proj = nn.Conv1d(config.text_dim, h, 1) if config.text_dim else None
        self.fuse = nn.Conv1d(h + extra, h, 1)
        self.unet = UNet1d(h, config.unet_levels)
        self.cluster = nn.Sequential(ConvBlock1d(h + config.style_dim, h), nn.Conv1d(h, m, 1))
        self.decoder = nn.ModuleList(
            ConvBlock1d((h + config.style_dim) * m if i == 0 else g * m, g * m, groups=m)
            for i in range(config.decoder_blocks)
        )
        self.output = nn.Conv1d(g * m, config.pose_dim * m, 1, groups=m)
        self.register_buffer("audio_mean", torch.zeros(config.n_mels))
        self.register_buffer("audio_std", torch.ones(config.n_mels))

    # -- the stages, exposed so strategies can work on intermediate activations ------------
    def encode_audio(self, audio: torch.Tensor, frames: int | None = None) -> torch.Tensor:
        """The audio encoder's ``(B, hidden, frames)`` features: a function of the audio alone.

        A strategy that freezes the encoder may compute them once per training window and
        pass them back as ``audio_features`` (``WindowBank.cache_audio_features``).
        """
        frames = frames or self.config.window
        return self.encoder((audio - self.audio_mean) / self.audio_std, frames)

    def encode(
        self,
        audio: torch.Tensor,
        speaker: torch.Tensor,
        text: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        frames: int | None = None,
        audio_features: torch.Tensor | None = None,
    ) -> Context:
        """Run encoder, style, U-Net and cluster classifier: everything before the decoder.

        ``audio_features``, when given, are :meth:`encode_audio`'s output for ``audio`` and
        replace the encoder pass.
        """
        frames = frames or self.config.window
        if audio_features is None:
            x = self.encode_audio(audio, frames)
        elif audio_features.shape[0] != audio.shape[0] or audio_features.shape[-1] != frames:
            raise ValueError(
                f"audio_features of shape {tuple(audio_features.shape)} do not match "
                f"{audio.shape[0]} windows of {frames} frames"
            )
        else:
            x = audio_features
        if self.text_proj is not None:
            if text is None:
                raise ValueError("this model was built with text features; pass text=")
            x = x + self.text_proj(text.transpose(1, 2))
        b = x.shape[0]
        style = self.style(speaker)[:, :, None].expand(b, -1, frames)
        parts = [x, style]
        if self.config.noise_dim:
            latent = self.latent(speaker)
            noise = latent if noise is None else noise + latent
            parts.append(noise[:, :, None].expand(b, -1, frames))
        x = self.unet(self.fuse(torch.cat(parts, dim=1)))
        x = torch.cat([x, style], dim=1)
        return Context(features=x, mode_logits=self.cluster(x))

    def decoder_input(self, context: Context) -> torch.Tensor:
        """Input of ``decoder.0``: the shared features, one copy per sub-generator."""
        return context.features.repeat(1, self.config.num_modes, 1)

    def run_decoder(self, z: torch.Tensor, start: int = 0, stop: int | None = None) -> torch.Tensor:
        """Apply decoder blocks ``start`` … ``stop - 1`` to ``z``."""
        for block in self.decoder[start:stop]:
            z = block(z)
        return z

    def mixture_weights(
        self, mode_logits: torch.Tensor, modes: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``(B, M, T)`` per-frame weights of the M sub-generators.

        From the cluster classifier H: its softmax (``config.mixture == "soft"``) or the one-hot
        of its most likely mode (``"hard"``: each frame is one sub-generator's pose, Mix-StAGE's
        inference), averaged over ``config.mixture_smoothing`` frames so that a change of mode
        cross-fades instead of jumping (a per-frame switch between specialized sub-generators
        makes the motion jitter: W1 of joint speed 320 against 145 with 5 frames on the default
        source, ``docs/model.md``). When ``modes`` (``(B, T)`` labels) is given, labelled frames
        take the one-hot label instead, as Mix-StAGE trains (thesis appendix B.2.1: only the
        sub-generator of the sample's cluster is updated); frames labelled ``-1`` keep H's
        weights.
        """
        m = self.config.num_modes
        if self.config.mixture == "hard":
            weights = F.one_hot(mode_logits.argmax(dim=1), m).to(mode_logits.dtype)
            weights = weights.transpose(1, 2)
            k = self.config.mixture_smoothing
            if k > 1:  # cross-fade mode switches over k frames instead of jumping
                weights = F.avg_pool1d(
                    F.pad(weights, (k // 2, k - 1 - k // 2), mode="replicate"), k, stride=1
                )
        else:
            weights = torch.softmax(mode_logits, dim=1)
        if modes is not None:
            labelled = modes >= 0
            one_hot = F.one_hot(modes.clamp(min=0).long(), m).to(weights.dtype).transpose(1, 2)
            weights = torch.where(labelled[:, None, :], one_hot, weights)
        return weights

    def head(
        self, z: torch.Tensor, mode_logits: torch.Tensor, modes: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Output layer and mode mixing: last decoder activation → ``(B, T, pose_dim)``.

        The M sub-generators' outputs are weighted per frame by :meth:`mixture_weights`.
        """
        b, _, t = z.shape
        y = self.output(z).view(b, self.config.num_modes, self.config.pose_dim, t)
        weights = self.mixture_weights(mode_logits, modes)
        return (y * weights[:, :, None, :]).sum(dim=1).transpose(1, 2)

    def forward(
        self,
        audio: torch.Tensor,
        speaker: torch.Tensor,
        text: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        frames: int | None = None,
        with_activations: bool = False,
        audio_features: torch.Tensor | None = None,
        modes: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        """Generate poses.

        Args:
            audio: ``(B, T_a, n_mels)`` log-mel features (raw, normalized inside).
            speaker: ``(B,)`` style-table rows.
            text: ``(B, T, text_dim)`` when the model has a text stream.
            noise: ``(B, noise_dim)`` per-window latent; zeros when omitted.
            frames: pose frames to produce (default: the training window).

            with_activations: also return the list of decoder activations (the input of
                ``decoder.0`` first, then the output of every block) for strategies that
                work on them.
            audio_features: precomputed :meth:`encode_audio` output for ``audio`` (skips the
                audio encoder; only valid while the encoder does not change).
            modes: ``(B, T)`` pose-mode labels that mix the sub-generators instead of the
                classifier's probabilities (training with labels; see :meth:`head`).

        Returns:
            ``(B, T, pose_dim)`` z-normalized poses and ``(B, M, T)`` mode logits
            (and the activations).
        """
        ctx = self.encode(audio, speaker, text, noise, frames, audio_features)
        z = self.decoder_input(ctx)
        activations = [z]
        for block in self.decoder:
            z = block(z)
            activations.append(z)
        poses = self.head(z, ctx.mode_logits, modes)
        if with_activations:
            return poses, ctx.mode_logits, activations
        return poses, ctx.mode_logits

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Every parameter gradient training may change (all but the mined latent table)."""
        return [p for name, p in self.named_parameters() if not name.startswith("latent.")]

    # -- speakers --------------------------------------------------------------------------
    def add_speaker(self, init: str | int = "mean") -> int:
        """Grow the style table by one row and return its index; existing rows keep values.

        Args:
            init: ``"mean"`` (mean of existing rows), ``"random"``, or a row index to copy.
        """
        old = self.style.weight.data
        if init == "mean":
            row = old.mean(0, keepdim=True)
        elif init == "random":
            row = torch.randn(1, old.shape[1], device=old.device, dtype=old.dtype) * 0.1
        else:
            row = old[int(init)].unsqueeze(0)
        table = nn.Embedding(old.shape[0] + 1, old.shape[1]).to(old.device, old.dtype)
        table.weight.data = torch.cat([old, row.clone()], dim=0)
        self.style = table
        lat = self.latent.weight.data
        latent = nn.Embedding(lat.shape[0] + 1, lat.shape[1]).to(lat.device, lat.dtype)
        latent.weight.data = torch.cat([lat, torch.zeros_like(lat[:1])], dim=0)
        latent.weight.requires_grad_(False)
        self.latent = latent
        self.config = self.config.with_speakers(table.num_embeddings)
        return table.num_embeddings - 1

    def block(self, name: str) -> nn.Module:
        """A named block: ``encoder``, ``unet``, ``style``, ``cluster``, ``decoder.K``,
        ``output`` (also ``fuse`` and ``text_proj``)."""
        try:
            return self.get_submodule(name)
        except AttributeError:
            names = ["encoder", "unet", "style", "cluster", "fuse", "output"] + [
                f"decoder.{i}" for i in range(len(self.decoder))
            ]
            raise ValueError(f"unknown block {name!r}; blocks are {names}") from None
