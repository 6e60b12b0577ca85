"""``personalize generate --format`` writes what pose-driven tools read (issue 12)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from typer.testing import CliRunner

from personalize.cli import app
from personalize.data.openpose import load_openpose
from personalize.data.poses import neck_relative, normalize

runner = CliRunner()


@pytest.fixture
def agent_dir(tiny_agent_dir, tmp_path) -> Path:
    return Path(shutil.copytree(tiny_agent_dir, tmp_path / "agent"))


@pytest.fixture
def speech(tmp_path) -> Path:
    t = np.arange(int(3.0 * 16000)) / 16000
    wave = 0.3 * np.sin(2 * np.pi * 180 * t) * (0.5 + 0.5 * np.sin(2 * np.pi * 3 * t))
    path = tmp_path / "talk.wav"
    sf.write(path, wave.astype(np.float32), 16000)
    return path


def _speaker(agent_dir: Path) -> str:
    from personalize import Agent

    return Agent.load(agent_dir).registry.names()[0]


def test_openpose_json_export_loads_back_to_the_generated_poses(agent_dir, speech, tmp_path):
    speaker = _speaker(agent_dir)
    npz, folder = tmp_path / "poses.npz", tmp_path / "openpose"
    common = [str(agent_dir), "--speaker", speaker, "--audio", str(speech)]
    assert runner.invoke(app, ["generate", *common, "--out", str(npz)]).exit_code == 0
    result = runner.invoke(
        app, ["generate", *common, "--out", str(folder), "--format", "openpose-json"]
    )
    assert result.exit_code == 0, result.output
    poses = np.load(npz)["poses"]
    files = sorted(folder.glob("*.json"))
    assert len(files) == len(poses)
    back = load_openpose(folder)
    # The importer applies pose/normalize: joints relative to the neck, scaled so that the
    # right shoulder is 167 from it; the neck keeps its (canvas) position. Compare there.
    want = neck_relative(normalize(poses))
    np.testing.assert_allclose(neck_relative(back), want, atol=0.05)


def test_pose_images_are_written_one_per_frame(agent_dir, speech, tmp_path):
    speaker = _speaker(agent_dir)
    folder = tmp_path / "images"
    result = runner.invoke(app, [
        "generate", str(agent_dir), "--speaker", speaker, "--audio", str(speech),
        "--out", str(folder), "--format", "pose-images", "--canvas", "256x192",
    ])  # fmt: skip
    assert result.exit_code == 0, result.output
    frames = sorted(folder.glob("*.png"))
    assert len(frames) == 45
    import imageio.v3 as iio

    image = iio.imread(frames[10])
    assert image.shape[:2] == (192, 256) and image.max() > 0


@pytest.mark.parametrize(
    "args, needle",
    [(["--format", "bvh"], "--format must be one of"),
     (["--format", "openpose-json", "--canvas", "big"], "--canvas must be")],
)  # fmt: skip
def test_bad_format_options_fail_before_loading_the_agent(tmp_path, speech, args, needle):
    missing = tmp_path / "no-agent"
    result = runner.invoke(app, [
        "generate", str(missing), "--speaker", "x", "--audio", str(speech),
        "--out", str(tmp_path / "out"), *args,
    ])  # fmt: skip
    assert result.exit_code == 1
    assert needle in result.output


@pytest.mark.parametrize(
    "extra, needle",
    [([], "either --data or --video"),
     (["--data", "x", "--video", "v.mp4"], "either --data or --video"),
     (["--video", "missing.mp4"], "does not exist")],
)  # fmt: skip
def test_add_speaker_takes_data_or_videos(agent_dir, tmp_path, extra, needle):
    before = (agent_dir / "manifest.json").read_bytes()
    result = runner.invoke(app, ["add-speaker", str(agent_dir), "maria", *extra])
    assert result.exit_code == 1 and needle in result.output
    assert (agent_dir / "manifest.json").read_bytes() == before


def test_learn_speaker_keeps_the_quality_reports_in_the_registry(tiny_agent, tiny_corpus):
    target = tiny_corpus.targets[0]
    report = {"frames": 120, "frames_with_body": 118, "longest_gap_s": 0.2}
    tiny_agent.learn_speaker(
        target.name, target.train.subset(minutes=1), strategy="adapter", iterations=2,
        holdout=0, data_quality=[report],
    )  # fmt: skip
    assert tiny_agent.registry.get(target.name).data_quality == [report]


def test_a_look_alike_name_is_refused_before_training(tiny_agent, tiny_corpus):
    from personalize.errors import ConfigError

    known = tiny_agent.registry.names()[0]
    target = tiny_corpus.targets[0]
    with pytest.raises(ConfigError, match=known):
        tiny_agent.learn_speaker(
            known.upper(), target.train.subset(minutes=1), strategy="adapter", iterations=2
        )
    assert known.upper() not in tiny_agent.registry.names()


def test_help_does_not_import_torch_and_demo_default_matches_the_demo():
    import subprocess
    import sys

    from personalize import demo
    from personalize.cli import experiments

    assert experiments.DEMO_PRETRAIN_ITERATIONS == demo.PRETRAIN_ITERATIONS
    code = "import sys, personalize.cli; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr
