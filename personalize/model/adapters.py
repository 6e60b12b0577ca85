"""Per-speaker low-rank adapters on a frozen shared generator (the ``adapter`` strategy).

A :class:`SpeakerAdapter` holds, for one speaker, LoRA-style low-rank deltas
ΔW = (α / r) · B A on the weights of chosen blocks, full *shift* deltas on the biases and
GroupNorm scales and offsets of chosen blocks (a FiLM-style per-channel scale and shift of their
features), plus the speaker's own style row. By default both cover every block after the audio
encoder (fuse, U-Net, decoder, output layer, cluster classifier) at rank 2 (issue 16; before it,
rank-4 deltas on the decoder, output and cluster blocks and no shifts). Generation applies
them with :func:`torch.func.functional_call`, so the shared weights are never written:
speakers learned this way cannot forget each other, by construction.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import torch
from torch import nn
from torch.func import functional_call

from personalize.errors import ConfigError

DEFAULT_BLOCKS = (
    "fuse", "unet", "decoder.0", "decoder.1", "decoder.2", "decoder.3", "output", "cluster",
)  # fmt: skip
"""Blocks whose weights get low-rank deltas: every block after the audio encoder (issue 16;
before it, only the decoder, the output layer and the cluster classifier). The encoder stays
as it is, so its features can be computed once per training window."""

HEAD_BLOCKS = ("decoder.0", "decoder.1", "decoder.2", "decoder.3", "output", "cluster")
"""The default blocks before issue 16."""

DEFAULT_SHIFTS: tuple[str, ...] = DEFAULT_BLOCKS
"""Blocks whose biases and norm affine parameters get shift deltas (:func:`shifted_params`)."""

_SHARED_EXCLUDE = ("style.", "latent.")
"""Per-speaker tables: not part of the shared base (they grow with every speaker)."""


def base_fingerprint(generator: nn.Module) -> str:
    """sha256 over the shared generator weights (style and latent tables excluded).

    Two agents can exchange adapter packs only when their fingerprints agree.
    """
    digest = hashlib.sha256()
    for name, tensor in sorted(generator.state_dict().items()):
        if name.startswith(_SHARED_EXCLUDE):
            continue
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def adapted_weights(generator: nn.Module, blocks: Sequence[str]) -> list[str]:
    """Names of the conv/linear weights inside ``blocks`` that receive a low-rank delta."""
    names = []
    for block in blocks:
        module = generator.block(block)
        prefix = block + "."
        for sub, child in module.named_modules():
            if isinstance(child, (nn.Conv1d, nn.Linear)):
                names.append(prefix + (sub + "." if sub else "") + "weight")
    if not names:
        raise ConfigError(f"blocks {list(blocks)} hold no conv or linear weight to adapt")
    return names


def _shiftable(module: nn.Module, prefix: str = "") -> list[str]:
    """Names of the conv/linear biases and GroupNorm affine parameters of ``module``."""
    names = []
    for sub, child in module.named_modules():
        head = prefix + (sub + "." if sub else "")
        if isinstance(child, (nn.Conv1d, nn.Conv2d, nn.Linear)) and child.bias is not None:
            names.append(head + "bias")
        elif isinstance(child, nn.GroupNorm) and child.affine:
            names += [head + "weight", head + "bias"]
    return names


def shifted_params(generator: nn.Module, blocks: Sequence[str]) -> list[str]:
    """Names of the biases and GroupNorm affine parameters inside ``blocks``.

    A delta on a bias shifts a layer's output channels; a delta on a GroupNorm weight and bias
    scales and shifts its normalized channels: together a FiLM-style per-channel modulation of
    the block's features, at one number per channel (hundreds of bytes per block).
    """
    names = [n for block in blocks for n in _shiftable(generator.block(block), block + ".")]
    if not names:
        raise ConfigError(f"shift blocks {list(blocks)} hold no bias or norm parameter to shift")
    return names


class SpeakerAdapter(nn.Module):
    """One speaker's low-rank deltas and style row.

    Args:
        generator: the shared generator the adapter belongs to (for shapes only).
        row: the speaker's style-table row.
        rank: r, the rank of every delta.
        blocks: generator blocks whose weights get deltas.
        alpha: scale of the deltas (ΔW = α / r · B A).
        seed: seeds the random initialization of the down-projections.
        shifts: generator blocks whose biases and norm parameters get full shift deltas
            (:func:`shifted_params`); empty (the default) for a LoRA-only adapter.
    """

    def __init__(
        self,
        generator: nn.Module,
        row: int,
        rank: int = 2,
        blocks: Sequence[str] = DEFAULT_BLOCKS,
        alpha: float = 1.0,
        seed: int = 0,
        shifts: Sequence[str] = DEFAULT_SHIFTS,
    ):
        super().__init__()
        if rank < 1:
            raise ConfigError(f"adapter rank must be >= 1, got {rank}")
        self.row = int(row)
        self.rank = int(rank)
        self.alpha = float(alpha)
        self.blocks = list(blocks)
        params = dict(generator.named_parameters())
        self.targets = adapted_weights(generator, blocks)
        self.down = nn.ParameterDict()
        self.up = nn.ParameterDict()
        # Seeded by the config, not the row, so a speaker learned alone or after others (in
        # parallel or in sequence) starts from the same adapter.
        gen = torch.Generator().manual_seed(int(seed))
        for name in self.targets:
            weight = params[name]
            fan_in = weight[0].numel()
            key = name.replace(".", "__")
            # LoRA initialization: A small random, B zero, so the adapter starts as identity.
            a = torch.randn(rank, fan_in, generator=gen) / fan_in**0.5
            self.down[key] = nn.Parameter(a.to(weight.device, weight.dtype))
            self.up[key] = nn.Parameter(weight.new_zeros(weight.shape[0], rank))
        style = params["style.weight"][self.row].detach().clone()
        self.style = nn.Parameter(style)
        self.shift = nn.ParameterDict()
        self.shift_targets: list[str] = []
        if shifts:
            self._add_shifts(generator, shifted_params(generator, shifts))

    def _add_shifts(self, generator: nn.Module, names: Sequence[str]) -> None:
        """Zero shift deltas on the named parameters: the adapter stays exactly the base."""
        params = dict(generator.named_parameters())
        overlap = sorted(set(names) & set(self.targets))
        if overlap:
            raise ConfigError(
                f"parameters {overlap[:3]} would get both a low-rank and a shift delta"
            )
        for name in names:
            if name in self.shift_targets:
                continue
            self.shift_targets.append(name)
            self.shift[name.replace(".", "__")] = nn.Parameter(torch.zeros_like(params[name]))

    def delta(self, name: str, shape: torch.Size) -> torch.Tensor:
        """ΔW of one adapted weight, reshaped to the weight's shape."""
        key = name.replace(".", "__")
        return (self.alpha / self.rank) * (self.up[key] @ self.down[key]).view(shape)

    def merged(self, generator: nn.Module) -> dict[str, torch.Tensor]:
        """Replacement tensors for :func:`functional_call`: W + ΔW and the style row."""
        params = dict(generator.named_parameters())
        out = {name: params[name] + self.delta(name, params[name].shape) for name in self.targets}
        for name in self.shift_targets:
            out[name] = params[name] + self.shift[name.replace(".", "__")]
        table = params["style.weight"].detach()
        onehot = torch.zeros(table.shape[0], 1, device=table.device, dtype=table.dtype)
        onehot[self.row] = 1.0
        out["style.weight"] = table * (1 - onehot) + onehot * self.style[None, :]
        return out

    @property
    def nbytes(self) -> int:
        """Bytes of the adapter's tensors."""
        return int(sum(p.numel() * p.element_size() for p in self.parameters()))

    def tensors(self) -> dict[str, torch.Tensor]:
        """The adapter as named tensors (for safetensors)."""
        out = {f"down.{k}": v.detach().cpu().contiguous() for k, v in self.down.items()}
        out.update({f"up.{k}": v.detach().cpu().contiguous() for k, v in self.up.items()})
        out.update({f"shift.{k}": v.detach().cpu().contiguous() for k, v in self.shift.items()})
        out["style"] = self.style.detach().cpu().contiguous()
        return out

    @classmethod
    def from_tensors(
        cls,
        generator: nn.Module,
        row: int,
        tensors: dict[str, torch.Tensor],
        rank: int,
        blocks: Sequence[str],
        alpha: float,
    ) -> SpeakerAdapter:
        """Rebuild an adapter saved with :meth:`tensors`, checking every shape.

        Which parameters carry shift deltas is read from the tensors' names (``shift.*``), so
        adapters saved before shifts existed (none) and after load through the same call.
        """
        adapter = cls(generator, row, rank, blocks, alpha, shifts=())  # shifts: from the names
        shiftable = {n for n, _ in generator.named_parameters() if n.endswith((".bias", ".weight"))}
        shifted = [
            k.partition(".")[2].replace("__", ".") for k in tensors if k.startswith("shift.")
        ]
        unknown = [n for n in shifted if n not in shiftable or n in adapter.targets]
        if unknown:
            raise ConfigError(f"adapter tensors shift parameters the model lacks: {unknown[:3]}")
        adapter._add_shifts(generator, shifted)
        expected = adapter.tensors()
        missing = sorted(set(expected) - set(tensors))
        extra = sorted(set(tensors) - set(expected))
        wrong = [k for k in expected if k in tensors and tensors[k].shape != expected[k].shape]
        if missing or extra or wrong:
            raise ConfigError(
                f"adapter tensors do not fit the model: missing {missing[:3]}, unexpected "
                f"{extra[:3]}, wrong shape {wrong[:3]}"
            )
        device = next(generator.parameters()).device
        with torch.no_grad():
            for k, v in tensors.items():
                kind, _, key = k.partition(".")
                target = adapter.style if kind == "style" else getattr(adapter, kind)[key]
                target.copy_(v.to(device))
        return adapter

    def layout_difference(self, other: SpeakerAdapter) -> str | None:
        """What keeps ``other`` from having this adapter's layout (the same low-rank
        parameters and alpha, shifted parameters and rank: the same tensor names and shapes),
        or None when it has it. Blending and warm starts need the same layout."""
        if self.targets != other.targets or self.alpha != other.alpha:
            return "low-rank blocks and alpha"
        if sorted(self.shift_targets) != sorted(other.shift_targets):
            return "shifted parameters"
        if self.rank != other.rank:
            return "rank"
        return None

    def blended(self, other: SpeakerAdapter, weight: float, row: int) -> SpeakerAdapter:
        """The exact interpolation (1 − w)·self + w·other, as a rank-2r adapter at ``row``."""
        if (difference := self.layout_difference(other)) is not None:
            raise ConfigError(f"only adapters of the same {difference} can be blended")
        mix = SpeakerAdapter.__new__(SpeakerAdapter)
        nn.Module.__init__(mix)
        mix.row, mix.rank, mix.alpha = row, 2 * self.rank, self.alpha
        mix.blocks, mix.targets = list(self.blocks), list(self.targets)
        mix.down, mix.up = nn.ParameterDict(), nn.ParameterDict()
        # (α/2r)·[2(1-w)B₁, 2wB₂]·[A₁; A₂] = (1-w)·(α/r)B₁A₁ + w·(α/r)B₂A₂
        for key in self.down:
            mix.down[key] = nn.Parameter(torch.cat([self.down[key], other.down[key]]).detach())
            mix.up[key] = nn.Parameter(
                torch.cat([2 * (1 - weight) * self.up[key], 2 * weight * other.up[key]], 1).detach()
            )
        mix.style = nn.Parameter(((1 - weight) * self.style + weight * other.style).detach())
        # Shifts enter the parameters additively: their mix is exactly the shifts' mix.
        mix.shift, mix.shift_targets = nn.ParameterDict(), list(self.shift_targets)
        for key in self.shift:
            mixed = (1 - weight) * self.shift[key] + weight * other.shift[key]
            mix.shift[key] = nn.Parameter(mixed.detach())
        return mix


class AdaptedGenerator(nn.Module):
    """The shared generator seen through one speaker's adapter (same call signature)."""

    def __init__(self, generator: nn.Module, adapter: SpeakerAdapter):
        super().__init__()
        self.base = generator
        self.adapter = adapter
        self.config = generator.config

    def forward(self, *args, **kwargs):
        return functional_call(self.base, self.adapter.merged(self.base), args, kwargs)
