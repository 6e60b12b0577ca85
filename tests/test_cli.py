"""The ``personalize`` command line, through typer's CliRunner and as a subprocess."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from typer.testing import CliRunner

from personalize.cli import INTERRUPTED, app
from personalize.matching import DEFAULT_AUDIO_WEIGHT

runner = CliRunner()

TEST_CORPUS = dict(seed=0, source_minutes=1.0, target_minutes=2.5, test_minutes=1.0, num_targets=2)
FAST = ["--strategy", "finetune", "--iterations", "20"]
COMMANDS = [
    "demo", "synth", "pretrain", "add-speaker", "speakers", "generate", "render", "evaluate",
    "strategies", "benchmark", "forget", "history", "rollback", "add-speakers",
    "export-speaker", "import-speaker", "extract", "serve",
]  # fmt: skip


def quiet_env() -> dict[str, str]:
    """Environment of CLI subprocesses: one torch thread (the test machine is shared)."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def run_cli(
    *args: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    """``python -m personalize.cli ARGS`` in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "personalize.cli", *map(str, args)],
        capture_output=True, text=True, timeout=timeout, cwd=cwd, env=quiet_env(),
    )  # fmt: skip


def invoke(*args: str):
    """``personalize ARGS`` through the CliRunner."""
    return runner.invoke(app, [str(a) for a in args])


def assert_one_line_error(stderr: str, *needles: str) -> str:
    """stderr is one ``error: ...`` line (no traceback) containing every needle."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: "), stderr
    assert "Traceback" not in stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def state(agent_dir: Path) -> tuple[int, list[str], bytes]:
    """(version, speakers, manifest bytes) of an agent directory."""
    from personalize import Agent

    agent = Agent.load(agent_dir)
    return agent.version, agent.registry.names(), (agent_dir / "manifest.json").read_bytes()


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """A small synthetic data folder: lec_cosmic (source), oliver, maher; train and test."""
    from personalize import synthetic

    path = tmp_path_factory.mktemp("cli-data") / "data"
    return synthetic.write_corpus(synthetic.make_corpus(**TEST_CORPUS), path)


@pytest.fixture
def agent_dir(tiny_agent_dir, tmp_path) -> Path:
    """A private copy of the tiny pretrained agent (speaker lec_cosmic)."""
    return Path(shutil.copytree(tiny_agent_dir, tmp_path / "agent"))


@pytest.fixture
def wav(tmp_path):
    """Write a wav file: ``wav(name, samples, rate=16000)``."""

    def write(name: str, samples: np.ndarray, rate: int = 16000) -> Path:
        path = tmp_path / name
        sf.write(path, np.asarray(samples, np.float32), rate)
        return path

    return write


@pytest.fixture(scope="module")
def speech_wav(data_dir) -> Path:
    """The first 6 s of a held-out clip of oliver (short: rendering it stays quick)."""
    wave, rate = sf.read(data_dir / "oliver" / "test" / "clip_000.wav", dtype="float32")
    path = data_dir.parent / "speech.wav"
    sf.write(path, wave[: 6 * rate], rate, "FLOAT")
    return path


# ------------------------------------------------------------------------------------- help


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command):
    result = invoke(command, "--help")
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output
    assert "Traceback" not in result.output


def test_root_help_lists_every_command_and_version():
    result = invoke("--help")
    assert result.exit_code == 0
    for command in COMMANDS:
        assert command in result.output
    version = invoke("--version")
    assert version.exit_code == 0 and version.output.startswith("personalize ")


def test_help_as_subprocess():
    result = run_cli("--help")
    assert result.returncode == 0, result.stderr
    assert "add-speaker" in result.stdout
    result = run_cli("add-speaker", "--help")
    assert result.returncode == 0 and "--minutes" in result.stdout


# ------------------------------------------------------------------------------- commands


def test_strategies_lists_registered_ones():
    from personalize import strategies

    result = invoke("strategies", "--json")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert {r["name"] for r in rows} == set(strategies.available())
    finetune = next(r for r in rows if r["name"] == "finetune")
    assert finetune["keeps"] == "nothing" and finetune["summary"]
    table = invoke("strategies")
    assert table.exit_code == 0 and "finetune" in table.stdout


def test_synth_writes_the_folder_format(tmp_path):
    out = tmp_path / "corpus"
    args = ["synth", out, "--seed", "3", "--source-minutes", "0.3", "--target-minutes", "0.3",
            "--test-minutes", "0.3", "--targets", "1", "--clip-seconds", "9"]  # fmt: skip
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.output
    meta = json.loads(result.stdout)
    assert meta["seed"] == 3 and meta["source"] == "lec_cosmic"
    assert (out / "corpus.json").is_file()
    for speaker in ("lec_cosmic", meta["targets"][0]):
        for split in ("train", "test"):
            folder = out / speaker / split
            wavs = sorted(folder.glob("*.wav"))
            assert wavs and all(w.with_suffix(".npz").is_file() for w in wavs)
            with np.load(wavs[0].with_suffix(".npz")) as z:
                assert z["poses"].shape[1:] == (52, 2) and int(z["fps"]) == 15
    again = invoke(*args)
    assert again.exit_code == 1
    assert_one_line_error(again.stderr, "already exists", "--overwrite")
    assert invoke(*args, "--overwrite").exit_code == 0


def test_workflow_pretrain_add_speaker_generate_render_evaluate(data_dir, speech_wav, tmp_path):
    agent = tmp_path / "agent"
    # pretrain as a real subprocess (the console-script path), the rest through CliRunner
    result = run_cli("pretrain", agent, "--data", data_dir, "--speaker", "lec_cosmic",
                     "--iterations", "30", "--json")  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["iterations"] == 30 and summary["version"] == 1
    assert set(summary["validation"]) >= {"pck", "fid"}  # lec_cosmic/test exists
    assert list(summary["baselines"]) == ["median", "retrieval", "truth"]

    again = invoke("pretrain", agent, "--data", data_dir, "--speaker", "lec_cosmic")
    assert again.exit_code == 1
    assert_one_line_error(again.stderr, "already holds an agent")

    result = invoke("add-speaker", agent, "oliver", "--data", data_dir, *FAST, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["speaker"] == "oliver" and report["version"] == 2
    assert report["iterations"] == 20 and report["strategy"] == "finetune"
    assert list(report["baselines"]) == ["median", "retrieval", "source", "truth"]

    result = invoke("speakers", agent, "--json")
    assert result.exit_code == 0, result.output
    described = json.loads(result.stdout)
    assert [s["name"] for s in described["speakers"]] == ["lec_cosmic", "oliver"]
    assert described["version"] == 2
    # the product default keeps up to 2 min of the source's inputs (here all of its 1 minute)
    assert described["speakers"][0]["memory_kind"] == "inputs"
    assert described["speakers"][0]["memory_bytes"] > 0
    assert invoke("speakers", agent).exit_code == 0

    npz, gif = tmp_path / "out" / "oliver.npz", tmp_path / "out" / "oliver.gif"
    result = invoke("generate", agent, "--speaker", "oliver", "--audio", speech_wav,
                    "--out", npz, "--render", gif)  # fmt: skip
    assert result.exit_code == 0, result.output
    with np.load(npz) as z:
        poses, fps = z["poses"], int(z["fps"])
    seconds = sf.info(speech_wav).duration
    assert poses.dtype == np.float32 and poses.shape[1:] == (52, 2)
    assert fps == 15 and abs(len(poses) - seconds * 15) <= 1
    assert gif.read_bytes()[:6] == b"GIF89a"

    matched = tmp_path / "out" / "oliver-matched.npz"
    result = invoke("generate", agent, "--speaker", "oliver", "--audio", speech_wav,
                    "--out", matched, "--match-motion", data_dir, "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    matching = json.loads(result.stdout)["motion_matching"]
    assert matching["segment"] == 10 and matching["candidates"] > 0
    assert matching["audio_weight"] == DEFAULT_AUDIO_WEIGHT
    posed = invoke("generate", agent, "--speaker", "oliver", "--audio", speech_wav, "--out",
                   tmp_path / "posed.npz", "--match-motion", data_dir, "--match-audio", "0",
                   "--json")  # fmt: skip
    assert json.loads(posed.stdout)["motion_matching"]["audio_weight"] == 0
    with np.load(matched) as a, np.load(tmp_path / "posed.npz") as b:
        assert not np.allclose(a["poses"], b["poses"])  # the speech term changed the matches
    alone = invoke("generate", agent, "--speaker", "oliver", "--audio", speech_wav,
                   "--out", matched, "--match-audio", "1")  # fmt: skip
    assert alone.exit_code == 1
    assert_one_line_error(alone.stderr, "--match-audio weighs speech in motion matching")
    with np.load(matched) as z:
        assert z["poses"].shape == poses.shape and not np.allclose(z["poses"], poses)
    plain = invoke("generate", agent, "--speaker", "oliver", "--audio", speech_wav,
                   "--out", matched, "--json")  # fmt: skip
    assert json.loads(plain.stdout)["motion_matching"] is None

    short = tmp_path / "short.npz"
    np.savez(short, poses=poses[:20], fps=15)
    truth = data_dir / "oliver" / "test" / "clip_000.npz"
    out_gif = tmp_path / "side.gif"
    result = invoke("render", short, out_gif, "--truth", truth, "--size", "96")
    assert result.exit_code == 0, result.output
    assert out_gif.read_bytes()[:6] == b"GIF89a"
    assert "rendering the first 20" in result.stderr  # truth is longer: trimmed, with a note

    result = invoke("evaluate", agent, "--data", data_dir, "--json")
    assert result.exit_code == 0, result.output
    evaluated = json.loads(result.stdout)
    scores = evaluated["scores"]
    assert set(scores) == {"lec_cosmic", "oliver"}  # maher is in the data but not learned
    assert 0 <= scores["oliver"]["pck"] <= 1 and scores["oliver"]["fid"] >= 0
    assert {"bc", "diversity", "grounding_pck", "grounding_bc"} <= set(scores["oliver"])
    baselines = evaluated["baselines"]  # from each speaker's train split in --data
    assert set(baselines) == {"lec_cosmic", "oliver"}
    assert list(baselines["oliver"]) == ["median", "retrieval", "source", "truth"]
    assert set(baselines["oliver"]["median"]) == set(scores["oliver"])
    table = invoke("evaluate", agent, "--data", data_dir)
    assert table.exit_code == 0, table.output
    for row in ("median", "retrieval", "source", "truth", "grounding"):
        assert row in table.stdout
    bare = invoke("evaluate", agent, "--data", data_dir, "--no-baselines", "--json")
    assert "baselines" not in json.loads(bare.stdout)
    assert json.loads(bare.stdout)["motion_matching"] is None
    matched = invoke("evaluate", agent, "--data", data_dir, "--no-baselines", "--match-motion",
                     "--json")  # fmt: skip
    assert matched.exit_code == 0, matched.output
    matched = json.loads(matched.stdout)
    assert matched["motion_matching"]["oliver"]["segment"] == 10
    bare_fid = json.loads(bare.stdout)["scores"]["oliver"]["fid"]
    assert matched["scores"]["oliver"]["fid"] != pytest.approx(bare_fid)
    one = invoke("evaluate", agent, "--data", data_dir / "oliver" / "test", "--speaker", "oliver")
    assert one.exit_code == 0, one.output
    assert "no baselines for 'oliver'" in one.stderr  # a folder of test clips: no train split
    lone = invoke("evaluate", agent, "--data", data_dir / "oliver" / "test", "--speaker",
                  "oliver", "--match-motion")  # fmt: skip
    assert lone.exit_code == 1
    assert_one_line_error(lone.stderr, "--match-motion needs the train split of 'oliver'")

    result = invoke("history", agent, "--json")
    assert [v["action"] for v in json.loads(result.stdout)] == ["pretrain", "learn oliver"]
    assert invoke("forget", agent, "oliver").exit_code == 0
    assert json.loads(invoke("speakers", agent, "--json").stdout)["version"] == 3
    assert invoke("rollback", agent, "2").exit_code == 0
    version, names, _ = state(agent)
    assert version == 4 and names == ["lec_cosmic", "oliver"]


def test_pretrain_and_add_speaker_from_a_pats_root(pats_root, tmp_path):
    """The PATS fixture (CC BY-NC 2.0, tests only): one 7.3 s interval of noah, no test split."""
    agent = tmp_path / "agent"
    result = invoke("pretrain", agent, "--data", pats_root, "--speaker", "noah",
                    "--iterations", "4")  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "no test data for 'noah'" in result.stderr
    assert json.loads(invoke("speakers", agent, "--json").stdout)["speakers"][0]["name"] == "noah"
    too_little = invoke("add-speaker", agent, "noah2", "--data", pats_root, *FAST)
    assert too_little.exit_code == 1
    assert_one_line_error(too_little.stderr, "noah2")  # not a PATS speaker: known ones listed
    result = invoke("evaluate", agent, "--data", pats_root)
    assert result.exit_code == 1
    assert_one_line_error(result.stderr, "no test data")


def test_benchmark_on_a_speaker_folder_data_dir(data_dir, tmp_path):
    out = tmp_path / "bench"
    args = ["benchmark", "--out", out, "--data", data_dir, "--source", "lec_cosmic"]
    args += ["--targets", "oliver,maher", "--strategies", "finetune", "--seeds", "1"]
    args += ["--iterations", "3", "--pretrain-iterations", "5", "--json"]
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)["summary"]
    assert list(summary) == ["finetune"] and summary["finetune"]["seeds"] == [0]
    assert (out / "report.md").is_file()
    bad = invoke("benchmark", "--out", out, "--data", data_dir, "--strategies", "finetune")
    assert bad.exit_code == 1
    assert_one_line_error(bad.stderr, "another configuration")


def test_benchmark_source_minutes_reach_the_corpus_and_a_refusal_writes_nothing(tmp_path, data_dir):
    out = tmp_path / "bench"
    bad = invoke("benchmark", "--out", out, "--source-minutes", "0", "--strategies", "finetune")
    assert bad.exit_code == 1
    assert_one_line_error(bad.stderr, "source_minutes must be a positive number")
    assert not (out / "config.json").exists()  # the corrected rerun of this --out is not blocked
    both = invoke("benchmark", "--out", out, "--source-minutes", "60", "--data", data_dir)
    assert both.exit_code == 1
    assert_one_line_error(both.stderr, "--source-minutes")


def test_pretrain_keeps_the_agent_default_of_source_inputs():
    import inspect

    from personalize import Agent
    from personalize.agent import SOURCE_KEEP_INPUTS_MINUTES
    from personalize.cli import pretrain

    cli_default = inspect.signature(pretrain).parameters["keep_inputs_minutes"].default
    api_default = inspect.signature(Agent.pretrain).parameters["keep_inputs_minutes"].default
    assert cli_default == api_default == SOURCE_KEEP_INPUTS_MINUTES == 2.0


def test_add_speaker_from_a_clip_folder_and_replace(agent_dir, data_dir):
    clips = data_dir / "maher" / "train"
    result = invoke("add-speaker", agent_dir, "Maher K.", "--data", clips, *FAST, "--minutes", "1")
    assert result.exit_code == 0, result.output
    version, names, _ = state(agent_dir)
    assert names == ["lec_cosmic", "Maher K."] and version == 2
    dup = invoke("add-speaker", agent_dir, "Maher K.", "--data", clips, *FAST)
    assert dup.exit_code == 1
    assert_one_line_error(dup.stderr, "already exists", "--replace")
    again = invoke("add-speaker", agent_dir, "Maher K.", "--data", clips, *FAST, "--replace",
                   "--minutes", "0")  # fmt: skip
    assert again.exit_code == 0, again.output
    assert state(agent_dir)[:2] == (3, ["lec_cosmic", "Maher K."])


# ----------------------------------------------------------------------------- bad inputs


def _pair_folder(root: Path, audio_seconds: float, pose_seconds: float) -> Path:
    """A clip folder of one pair whose audio and poses last the given durations."""
    from personalize import synthetic

    folder = root / "clips"
    folder.mkdir()
    corpus = synthetic.make_corpus(**TEST_CORPUS)
    wave = corpus.targets[0].synthesize("train", 0, features=False).wave
    sf.write(folder / "c.wav", wave[: int(audio_seconds * 16000)], 16000, "FLOAT")
    poses = corpus.targets[0].train.clips[0].poses[: int(pose_seconds * 15)]
    np.savez(folder / "c.npz", poses=poses, fps=15)
    return folder


def _bad_cases(agent: Path, data: Path, tmp: Path, wav, speech: Path) -> dict[str, tuple]:
    out = tmp / "o.npz"
    no_pairs = tmp / "nopairs"
    no_pairs.mkdir()
    sf.write(no_pairs / "lonely.wav", np.random.default_rng(0).normal(0, 0.1, 16000), 16000)
    silent = wav("silent.wav", np.zeros(32000))
    short = wav("short.wav", np.random.default_rng(0).normal(0, 0.1, 80))  # 5 ms
    mismatched = _pair_folder(tmp, audio_seconds=12.0, pose_seconds=6.0)
    return {
        "unknown speaker": (["generate", agent, "--speaker", "nobody", "--audio", speech,
                             "--out", out], ["nobody", "lec_cosmic"]),
        "missing audio": (["generate", agent, "--speaker", "lec_cosmic", "--audio",
                           tmp / "none.wav", "--out", out], ["none.wav", "does not exist"]),
        "silent audio": (["generate", agent, "--speaker", "lec_cosmic", "--audio", silent,
                          "--out", out], ["silent"]),
        "too-short audio": (["generate", agent, "--speaker", "lec_cosmic", "--audio", short,
                             "--out", out], ["too short"]),
        "data without pairs": (["add-speaker", agent, "zed", "--data", no_pairs, *FAST],
                               ["no clip pairs", "lonely.wav"]),
        "unknown strategy": (["add-speaker", agent, "zed", "--data", data, "--strategy", "nope"],
                             ["nope", "finetune"]),
        "slash in name": (["add-speaker", agent, "a/b", "--data", data, *FAST],
                          ["path separator"]),
        "mismatched durations": (["add-speaker", agent, "zed", "--data", mismatched, *FAST,
                                  "--minutes", "0"], ["disagree in duration", "c.wav"]),
        "speaker not in data": (["add-speaker", agent, "zed", "--data", data, *FAST],
                                ["zed", "oliver"]),
        "too little data": (["add-speaker", agent, "oliver", "--data", data, *FAST,
                             "--minutes", "30"], ["--minutes 0"]),
        "bad setting": (["add-speaker", agent, "oliver", "--data", data, *FAST,
                         "--set", "wings=3"], ["wings"]),
        "unknown version": (["rollback", agent, "7"], ["version 7"]),
        "forget unknown": (["forget", agent, "nobody"], ["nobody", "lec_cosmic"]),
        "missing data dir": (["evaluate", agent, "--data", tmp / "nodata"], ["nodata"]),
        "render bad suffix": (["render", data / "oliver" / "test" / "clip_000.npz",
                               tmp / "x.png"], [".png"]),
    }  # fmt: skip


BAD_CASES = [
    "unknown speaker", "missing audio", "silent audio", "too-short audio", "data without pairs",
    "unknown strategy", "slash in name", "mismatched durations", "speaker not in data",
    "too little data", "bad setting", "unknown version", "forget unknown", "missing data dir",
    "render bad suffix",
]  # fmt: skip


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_is_one_line_and_leaves_the_agent_unchanged(
    case, agent_dir, data_dir, tmp_path, wav, speech_wav
):
    before = state(agent_dir)
    args, needles = _bad_cases(agent_dir, data_dir, tmp_path, wav, speech_wav)[case]
    result = invoke(*args)
    assert result.exit_code == 1, result.output
    assert_one_line_error(result.stderr, *needles)
    assert state(agent_dir) == before


def test_bad_inputs_as_subprocess(agent_dir, data_dir, tmp_path, wav, speech_wav):
    """The real process prints one line on stderr too (no rich traceback)."""
    cases = _bad_cases(agent_dir, data_dir, tmp_path, wav, speech_wav)
    before = state(agent_dir)
    for case in ("unknown speaker", "silent audio", "slash in name"):
        args, needles = cases[case]
        result = run_cli(*args)
        assert result.returncode == 1, (case, result.stderr)
        assert_one_line_error(result.stderr, *needles)
        assert result.stdout == ""
    assert state(agent_dir) == before


def test_corrupt_agent_dirs(agent_dir, tmp_path):
    garbage = Path(shutil.copytree(agent_dir, tmp_path / "garbage"))
    (garbage / "manifest.json").write_text("{ not json")
    result = invoke("speakers", garbage)
    assert result.exit_code == 1
    assert_one_line_error(result.stderr, "manifest.json", "corrupt")

    missing = Path(shutil.copytree(agent_dir, tmp_path / "missing"))
    blob = next((missing / "blobs").glob("*.safetensors"))
    blob.unlink()
    for args in (["speakers", missing], ["history", missing],
                 ["add-speaker", missing, "zed", "--data", tmp_path, *FAST]):  # fmt: skip
        result = invoke(*args)
        assert result.exit_code == 1, result.output
        assert_one_line_error(result.stderr, "corrupt", blob.name)
    assert not blob.exists()

    not_an_agent = tmp_path / "empty"
    not_an_agent.mkdir()
    result = invoke("speakers", not_an_agent)
    assert result.exit_code == 1
    assert_one_line_error(result.stderr, "not an agent directory")
    result = invoke("speakers", tmp_path / "nowhere")
    assert_one_line_error(result.stderr, "does not exist")
    assert not (tmp_path / "nowhere").exists()  # looking does not create it


def test_interrupt_exits_130_and_leaves_the_agent_unchanged(agent_dir, data_dir, monkeypatch):
    from personalize.agent import Agent

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    before = state(agent_dir)
    monkeypatch.setattr(Agent, "learn_speaker", interrupted)
    result = invoke("add-speaker", agent_dir, "oliver", "--data", data_dir, *FAST)
    assert result.exit_code == 130
    assert result.stderr.strip().splitlines()[-1] == INTERRUPTED
    assert state(agent_dir) == before


def test_add_speaker_waits_for_the_lock_then_gives_up_clearly(agent_dir, data_dir):
    from personalize.storage import agent_lock

    held, release = threading.Event(), threading.Event()

    def hold() -> None:
        with agent_lock(agent_dir):
            held.set()
            release.wait(60)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        assert held.wait(10)
        before = state(agent_dir)
        result = invoke("add-speaker", agent_dir, "oliver", "--data", data_dir, *FAST,
                        "--wait", "0.5")  # fmt: skip
    finally:
        release.set()
        holder.join()
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("waiting for another process")
    assert lines[-1].startswith("error: ") and "locked by another process" in lines[-1]
    assert state(agent_dir) == before


# ------------------------------------------------------------------------ adapter packs


def test_add_speakers_in_parallel_then_move_a_pack_to_another_agent(
    agent_dir, data_dir, tiny_agent_dir, tmp_path
):
    before = state(agent_dir)
    taken = invoke("add-speakers", agent_dir, "--data", data_dir, "--iterations", "5")
    assert taken.exit_code == 1  # lec_cosmic, the source speaker, is in the folder too
    assert_one_line_error(taken.stderr, "already knows lec_cosmic", "nothing was learned")
    assert state(agent_dir) == before

    learned = invoke("add-speakers", agent_dir, "--data", data_dir, "--speakers", "oliver,maher",
                     "--workers", "2", "--iterations", "5", "--minutes", "1", "--json")  # fmt: skip
    assert learned.exit_code == 0, learned.stderr
    records = json.loads(learned.stdout)
    assert [r["name"] for r in records] == ["maher", "oliver"]
    assert all(r["strategy"] == "adapter" for r in records)
    version, names, _ = state(agent_dir)
    assert version == before[0] + 1 and names == ["lec_cosmic", "maher", "oliver"]

    pack = tmp_path / "oliver.safetensors"
    assert invoke("export-speaker", agent_dir, "oliver", pack).exit_code == 0
    shared = invoke("export-speaker", agent_dir, "lec_cosmic", tmp_path / "no.safetensors")
    assert_one_line_error(shared.stderr, "lec_cosmic", "adapter")

    other = Path(shutil.copytree(tiny_agent_dir, tmp_path / "other"))
    imported = invoke("import-speaker", other, pack)
    assert imported.exit_code == 0, imported.stderr
    assert state(other)[1] == ["lec_cosmic", "oliver"]
    again = state(other)
    twice = invoke("import-speaker", other, pack)
    assert_one_line_error(twice.stderr, "oliver", "already exists")
    assert state(other) == again
    renamed = invoke("import-speaker", other, pack, "--name", "oliver_copy")
    assert renamed.exit_code == 0, renamed.stderr

    from personalize import Agent

    a, b = Agent.load(agent_dir), Agent.load(other)
    features = np.random.default_rng(0).normal(size=(400, 64)).astype(np.float32)
    for name in ("oliver", "oliver_copy"):
        np.testing.assert_array_equal(
            a.generate(features=features, speaker="oliver"),
            b.generate(features=features, speaker=name),
        )
