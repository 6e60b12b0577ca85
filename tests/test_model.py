"""Tests of the crossmodal GAN (SPEC 3): shapes, speakers, named blocks, modes, save/load."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from personalize.data.poses import PoseStats
from personalize.errors import AgentStorageError, ConfigError
from personalize.model import (
    PRESETS,
    GestureModel,
    ModelConfig,
    align_modes,
    assign_modes,
    default_device,
    fit_modes,
    mode_features,
    preset_config,
)
from personalize.model.gesture_model import CONFIG_NAME, STATS_NAME, WEIGHTS_NAME


def _inputs(batch: int = 3, seed: int = 0, speakers: int = 1):
    g = torch.Generator().manual_seed(seed)
    audio = torch.randn(batch, 427, 64, generator=g) - 5
    speaker = torch.arange(batch) % speakers
    return audio, speaker


def _model(seed: int = 0, **overrides) -> GestureModel:
    torch.manual_seed(seed)
    return GestureModel(preset_config("cpu", **overrides)).eval()


def _stats() -> PoseStats:
    rng = np.random.default_rng(0)
    return PoseStats.fit(rng.normal(0, 50, (40, 52, 2)).astype(np.float32))


# -- shapes -------------------------------------------------------------------------------


def test_cpu_preset_shapes():
    model = _model(num_speakers=2)
    cfg = model.config
    audio, speaker = _inputs(3, speakers=2)
    poses, logits, acts = model.generator(audio, speaker, with_activations=True)
    assert poses.shape == (3, 64, 96) and logits.shape == (3, cfg.num_modes, 64)
    assert len(acts) == 1 + cfg.decoder_blocks
    m = cfg.num_modes
    assert acts[0].shape == (3, (cfg.hidden + cfg.style_dim) * m, 64)
    assert all(a.shape == (3, cfg.decoder_channels * m, 64) for a in acts[1:])
    assert model.discriminator(poses).shape == (3, 64 // 2 ** len(cfg.disc_channels))
    assert model.style_encoder(poses).shape == (3, 2)
    noise = torch.randn(3, cfg.noise_dim)
    assert model.generator(audio, speaker, noise=noise)[0].shape == (3, 64, 96)
    assert model.generator(audio, speaker, frames=32)[0].shape == (3, 32, 96)
    assert model.mode_centers.shape == (m, 2 * 96 + 1)


def test_paper_preset_forward_batch_2():
    cfg = preset_config("paper")
    assert (cfg.hidden, cfg.unet_levels, cfg.style_dim, cfg.num_modes) == (256, 5, 10, 8)
    torch.manual_seed(0)
    model = GestureModel(cfg).eval()
    audio, speaker = _inputs(2)
    with torch.no_grad():
        poses, logits = model.generator(audio, speaker)
        assert poses.shape == (2, 64, 96) and logits.shape == (2, 8, 64)
        assert model.discriminator(poses).shape == (2, 16)
        assert torch.isfinite(poses).all()
    n_gen = sum(p.numel() for p in model.generator.parameters())
    assert 4e6 < n_gen < 15e6  # docs/model.md records the exact count


def test_presets_and_config_validation():
    assert set(PRESETS) == {"cpu", "paper"}
    assert preset_config("cpu").preset == "cpu"
    with pytest.raises(ConfigError, match="unknown preset 'gpu'"):
        preset_config("gpu")
    with pytest.raises(ConfigError, match="unet_levels"):
        preset_config("cpu", unet_levels=7)
    with pytest.raises(ConfigError, match="invalid model config"):
        preset_config("cpu", hidden_size=3)
    with pytest.raises(ValueError):
        ModelConfig(not_a_field=1)


def test_noise_changes_output_and_is_zero_by_default():
    model = _model()
    audio, speaker = _inputs(2)
    with torch.no_grad():
        base = model.generator(audio, speaker)[0]
        zeros = model.generator(audio, speaker, noise=torch.zeros(2, 16))[0]
        other = model.generator(audio, speaker, noise=torch.ones(2, 16))[0]
    assert torch.equal(base, zeros)
    assert not torch.allclose(base, other)


# -- speakers -----------------------------------------------------------------------------


def test_add_speaker_grows_tables_and_keeps_old_rows():
    model = _model(num_speakers=2)
    with torch.no_grad():
        model.generator.style.weight[1] += 0.5
    old_style = model.generator.style.weight.detach().clone()
    old_cls = model.style_encoder.classify.weight.detach().clone()
    audio, speaker = _inputs(4, speakers=2)
    with torch.no_grad():
        before = model.generator(audio, speaker)[0]
        logits_before = model.style_encoder(before)
    row = model.add_speaker()
    assert row == 2 and model.num_speakers == 3 and model.config.num_speakers == 3
    table = model.generator.style.weight.detach()
    assert table.shape == (3, model.config.style_dim)
    assert torch.equal(table[:2], old_style)  # bit-identical
    torch.testing.assert_close(table[2], old_style.mean(0))
    assert torch.equal(model.generator.latent.weight[2], torch.zeros(16))
    assert not model.generator.latent.weight.requires_grad
    cls = model.style_encoder.classify
    assert cls.out_features == 3 and torch.equal(cls.weight[:2], old_cls)
    with torch.no_grad():
        after = model.generator(audio, speaker)[0]
        assert torch.equal(after, before)  # old speakers generate exactly as before
        assert torch.equal(model.style_encoder(before)[:, :2], logits_before)
        assert model.generator(audio, torch.full((4,), 2))[0].shape == (4, 64, 96)


def test_add_speaker_other_inits():
    model = _model(num_speakers=2)
    row = model.add_speaker(init=0)
    assert torch.equal(model.generator.style.weight[row], model.generator.style.weight[0])
    row = model.add_speaker(init="random")
    assert row == 3 and not torch.equal(
        model.generator.style.weight[row], model.generator.style.weight[:3].mean(0)
    )


def test_trainable_parameters_exclude_the_latent_table():
    gen = _model().generator
    names = {id(p): n for n, p in gen.named_parameters()}
    trainable = {names[id(p)] for p in gen.trainable_parameters()}
    assert "latent.weight" not in trainable and "style.weight" in trainable
    assert trainable == set(names.values()) - {"latent.weight"}


# -- named blocks -------------------------------------------------------------------------


def test_named_blocks():
    gen = _model().generator
    assert gen.block("decoder.3") is gen.decoder[3]
    assert gen.block("decoder.0") is gen.decoder[0]
    for name in ("encoder", "unet", "style", "cluster", "output", "fuse"):
        assert gen.block(name) is getattr(gen, name)
    gen.add_speaker()
    assert gen.block("style") is gen.style  # the grown table, not a stale one


@pytest.mark.parametrize("name", ["decoder.4", "decoders", "head", "unet.up.9"])
def test_unknown_block_lists_the_blocks(name):
    gen = _model().generator
    with pytest.raises(ValueError, match=r"unknown block .*decoder\.3"):
        gen.block(name)


def test_run_decoder_and_head_reproduce_forward():
    gen = _model().generator
    audio, speaker = _inputs(2)
    with torch.no_grad():
        poses, logits, acts = gen(audio, speaker, with_activations=True)
        ctx = gen.encode(audio, speaker)
        z = gen.run_decoder(gen.decoder_input(ctx), 0, 3)
        torch.testing.assert_close(z, acts[3])
        torch.testing.assert_close(gen.head(gen.run_decoder(z, 3), ctx.mode_logits), poses)


def _sub_generator_outputs(gen, audio, speaker) -> tuple[torch.Tensor, torch.Tensor]:
    """Each sub-generator's poses ``(B, M, T, 96)`` and the mode logits, computed by hand."""
    ctx = gen.encode(audio, speaker)
    z = gen.run_decoder(gen.decoder_input(ctx))
    b, _, t = z.shape
    y = gen.output(z).view(b, gen.config.num_modes, gen.config.pose_dim, t).transpose(2, 3)
    return y, ctx.mode_logits


def test_hard_mixture_outputs_the_most_likely_modes_sub_generator():
    gen = _model(mixture="hard", mixture_smoothing=1).generator
    audio, speaker = _inputs(2)
    with torch.no_grad():
        poses, logits = gen(audio, speaker)
        y, logits_by_hand = _sub_generator_outputs(gen, audio, speaker)
    best = logits_by_hand.argmax(dim=1)  # (B, T)
    expected = torch.gather(y, 1, best[:, None, :, None].expand(-1, 1, -1, y.shape[-1]))[:, 0]
    torch.testing.assert_close(poses, expected)
    torch.testing.assert_close(logits, logits_by_hand)


def test_hard_mixture_smoothing_is_a_moving_average_of_the_one_hot_weights():
    gen = _model(mixture="hard", mixture_smoothing=5).generator
    logits = torch.full((1, gen.config.num_modes, 20), -1.0)
    logits[0, 2, :10] = 1.0  # mode 2 for ten frames, then mode 5
    logits[0, 5, 10:] = 1.0
    w = gen.mixture_weights(logits)
    torch.testing.assert_close(w.sum(dim=1), torch.ones(1, 20))
    assert float(w[0, 2, 7]) == 1.0 and float(w[0, 5, 12]) == 1.0  # far from the switch
    torch.testing.assert_close(w[0, 2, 8:12], torch.tensor([0.8, 0.6, 0.4, 0.2]))
    assert preset_config("cpu").mixture_smoothing == 5


def test_soft_mixture_is_the_softmax_weighted_sum_and_old_configs_load_soft():
    assert ModelConfig().mixture == "soft"  # configs saved before the field existed
    assert preset_config("cpu").mixture == "hard"
    gen = _model(mixture="soft").generator
    audio, speaker = _inputs(2)
    with torch.no_grad():
        poses, _ = gen(audio, speaker)
        y, logits = _sub_generator_outputs(gen, audio, speaker)
    expected = (y * torch.softmax(logits, dim=1)[..., None]).sum(dim=1)
    torch.testing.assert_close(poses, expected)


@pytest.mark.parametrize("mixture", ["soft", "hard"])
def test_mode_labels_pick_the_labelled_sub_generator_and_minus_one_keeps_h(mixture):
    gen = _model(mixture=mixture).generator
    audio, speaker = _inputs(2)
    modes = torch.randint(
        0, gen.config.num_modes, (2, 64), generator=torch.Generator().manual_seed(1)
    )
    modes[1] = -1  # the second row (e.g. a pseudo target) keeps the classifier's mixture
    with torch.no_grad():
        labelled, _ = gen(audio, speaker, modes=modes)
        free, _ = gen(audio, speaker)
        y, _ = _sub_generator_outputs(gen, audio, speaker)
    picked = torch.gather(y[:1], 1, modes[:1, None, :, None].expand(-1, 1, -1, y.shape[-1]))[:, 0]
    torch.testing.assert_close(labelled[:1], picked)
    torch.testing.assert_close(labelled[1:], free[1:])


# -- pose modes ---------------------------------------------------------------------------


def test_kmeans_modes_recover_planted_clusters():
    rng = np.random.default_rng(0)
    centers = rng.normal(0, 5, (4, 96)).astype(np.float32)
    labels = rng.integers(0, 4, 60)  # one planted mode per window, held still
    z = centers[labels][:, None, :] + rng.normal(0, 0.05, (60, 16, 96)).astype(np.float32)
    feats = mode_features(z)
    assert feats.shape == (60, 16, 193)
    np.testing.assert_array_equal(feats[:, 0, 96:192], 0)  # first velocity is zero
    fitted = fit_modes(z, 4, seed=0)
    assert fitted.shape == (4, 193) and fitted.dtype == np.float32
    found = assign_modes(z, fitted)
    assert found.shape == (60, 16) and found.dtype == np.int64
    # The same partition as planted, up to a permutation of the labels.
    mapping = {}
    for planted, window in zip(labels, found, strict=True):
        assert len(set(window.tolist())) == 1
        mapping.setdefault(int(planted), int(window[0]))
        assert mapping[int(planted)] == int(window[0])
    assert len(set(mapping.values())) == 4
    np.testing.assert_array_equal(fit_modes(z, 4, seed=0), fitted)  # deterministic


def test_align_modes_matches_each_row_to_its_nearest_reference_one_to_one():
    reference = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], np.float32)
    # Row 0 is nearest to reference 1, row 1 to reference 2, row 2 to reference 0.
    table = np.array([[9.0, 1.0], [1.0, 9.0], [0.5, 0.5]], np.float32)
    aligned = align_modes(table, reference)
    np.testing.assert_array_equal(aligned, table[[2, 0, 1]])
    assert aligned.dtype == np.float32
    # One to one even where greedy nearest would pick a row twice: both rows are nearest to
    # reference 0; the least total distance gives the farther one to reference 1.
    crowded = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 30.0]], np.float32)
    np.testing.assert_array_equal(align_modes(crowded, reference), crowded[[0, 1, 2]])
    with pytest.raises(ValueError, match="cannot align"):
        align_modes(table[:2], reference)


# -- save / load --------------------------------------------------------------------------


def test_save_load_round_trip_is_bit_exact(tmp_path):
    model = _model(num_speakers=2)
    with torch.no_grad():
        model.mode_centers.normal_()
        model.generator.audio_mean.fill_(-4.0)
    stats = _stats()
    model.save_pretrained(tmp_path / "m", stats=stats)
    files = {p.name for p in (tmp_path / "m").iterdir()}
    assert files == {CONFIG_NAME, WEIGHTS_NAME, STATS_NAME}
    config = json.loads((tmp_path / "m" / CONFIG_NAME).read_text())
    assert list(config) == sorted(config) and config["num_speakers"] == 2
    loaded, stats2 = GestureModel.from_pretrained(tmp_path / "m", device="cpu")
    assert not loaded.training and loaded.config == model.config
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    audio, speaker = _inputs(3, speakers=2)
    with torch.no_grad():
        assert torch.equal(loaded.generator(audio, speaker)[0], model.generator(audio, speaker)[0])
    np.testing.assert_array_equal(stats2.mean, stats.mean)
    np.testing.assert_array_equal(stats2.fill, stats.fill)


def test_load_never_unpickles(tmp_path, monkeypatch):
    _model().save_pretrained(tmp_path / "m", stats=_stats())
    for name in (WEIGHTS_NAME, STATS_NAME):
        head = (tmp_path / "m" / name).read_bytes()[:16]
        assert not head.startswith(b"\x80")  # not a pickle stream
        assert not head.startswith(b"PK")  # not a torch zip archive

    def forbidden(*args, **kwargs):
        raise AssertionError("unpickling is not allowed")

    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(torch, "load", forbidden)
    model, stats = GestureModel.from_pretrained(tmp_path / "m", device="cpu")
    assert stats is not None and model.num_speakers == 1


def _rewrite(path, change):
    tensors = load_file(str(path))
    change(tensors)
    save_file(tensors, str(path))


def test_wrong_shape_missing_and_unexpected_keys_are_named(tmp_path):
    folder = tmp_path / "m"
    _model().save_pretrained(folder)
    weights = folder / WEIGHTS_NAME
    original = weights.read_bytes()

    def wrong_shape(t):
        t["generator.output.weight"] = torch.zeros(3, 3)

    _rewrite(weights, wrong_shape)
    with pytest.raises(AgentStorageError, match=r"wrong shape generator\.output\.weight"):
        GestureModel.from_pretrained(folder, device="cpu")
    weights.write_bytes(original)
    _rewrite(weights, lambda t: t.pop("discriminator.score.bias"))
    with pytest.raises(AgentStorageError, match=r"missing \['discriminator\.score\.bias'\]"):
        GestureModel.from_pretrained(folder, device="cpu")
    weights.write_bytes(original)
    _rewrite(weights, lambda t: t.update(extra=torch.zeros(1)))
    with pytest.raises(AgentStorageError, match=r"unexpected \['extra'\]"):
        GestureModel.from_pretrained(folder, device="cpu")


def test_corrupt_or_missing_files(tmp_path):
    folder = tmp_path / "m"
    _model().save_pretrained(folder)
    (folder / WEIGHTS_NAME).write_bytes(b"garbage" * 10)
    with pytest.raises(AgentStorageError, match="is corrupt"):
        GestureModel.from_pretrained(folder, device="cpu")
    (folder / WEIGHTS_NAME).unlink()
    with pytest.raises(AgentStorageError, match="is missing"):
        GestureModel.from_pretrained(folder, device="cpu")
    config = json.loads((folder / CONFIG_NAME).read_text())
    (folder / CONFIG_NAME).write_text(json.dumps({**config, "bogus": 1}))
    with pytest.raises(AgentStorageError, match="not a valid model config"):
        GestureModel.from_pretrained(folder, device="cpu")
    (folder / CONFIG_NAME).unlink()
    with pytest.raises(AgentStorageError, match="config.json is missing"):
        GestureModel.from_pretrained(folder, device="cpu")


def test_device_follows_to():
    model = _model()
    assert model.device == torch.device("cpu")
    assert default_device().type == ("cuda" if torch.cuda.is_available() else "cpu")
    moved = model.to("meta")  # a device without storage: no GPU needed to check the plumbing
    assert moved.device.type == "meta"
    assert all(p.device.type == "meta" for p in moved.parameters())
    if torch.cuda.is_available():  # pragma: no cover - only on GPU machines
        gpu = _model().to("cuda")
        audio, speaker = _inputs(2)
        assert gpu.generator(audio.cuda(), speaker.cuda())[0].device.type == "cuda"


def test_clone_is_independent():
    model = _model()
    twin = model.clone()
    for (k, a), b in zip(model.state_dict().items(), twin.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    with torch.no_grad():
        twin.generator.output.weight.add_(1.0)
    assert not torch.equal(twin.generator.output.weight, model.generator.output.weight)
