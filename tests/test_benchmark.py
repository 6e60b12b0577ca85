"""The benchmark on a reduced run: structure of the report, R-matrix arithmetic, resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest

from personalize import metrics
from personalize.benchmark import BenchmarkConfig, run_benchmark, summarize
from personalize.benchmark.report import PER_SPEAKER
from personalize.errors import ConfigError
from personalize.matching import DEFAULT_AUDIO_WEIGHT

SMALL = dict(
    strategies=["finetune", "cdiffgan"],
    seeds=[0],
    iterations=8,
    pretrain_iterations=20,
    targets=["oliver", "maher"],
    corpus_sizes=dict(source_minutes=4.0, target_minutes=2.5, test_minutes=1.0),
    strategy_settings={"cdiffgan": {"shift_steps": 3}},
)


def _bench_module(name: str):
    """A script of bench/, imported as a module."""
    import importlib
    import sys
    from pathlib import Path

    bench = str(Path(__file__).resolve().parents[1] / "bench")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    return importlib.import_module(name)


def _same(a, b) -> bool:
    # JSON text comparison: the R matrices hold NaN for unlearned cells, and NaN != NaN.
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    result = run_benchmark(BenchmarkConfig(**SMALL), out)
    return out, result


def test_report_structure_and_r_matrices(small_run):
    out, result = small_run
    report = json.loads((out / "report.json").read_text())
    assert set(report["summary"]) == {"finetune", "cdiffgan"}
    for cell in report["cells"]:
        for key in ("pck", "fid", "l1", "w1_speed"):
            r = np.array(cell["R"][key], dtype=float)
            assert r.shape == (2, 2)
            assert np.isnan(r[0, 1])  # maher is not learned after the first experience
            assert np.all(np.isfinite(r[np.tril_indices(2)]))
        assert len(cell["seconds"]) == 2
    # one row in the main table and one in each per-speaker table
    assert (out / "report.md").read_text().count("| finetune |") == 1 + len(PER_SPEAKER)
    header = next(line for line in (out / "report.md").read_text().splitlines()
                  if line.startswith("| strategy | seeds |"))  # fmt: skip
    columns = [c.strip() for c in header.strip("|").split(" | ")]
    assert columns.index("forgetting diversity ↓") == columns.index("final diversity") + 1


def test_summary_matches_the_r_matrix_arithmetic(small_run):
    _, result = small_run
    summary = summarize(result)
    for cell in result["cells"]:
        pck = np.array(cell["R"]["pck"], dtype=float)
        fid = np.array(cell["R"]["fid"], dtype=float)
        entry = summary[cell["strategy"]]["mean"]
        assert entry["final_pck"] == pytest.approx(np.mean(pck[-1]))
        assert entry["forget_pck"] == pytest.approx(pck[0, 0] - pck[1, 0])
        assert entry["final_fid"] == pytest.approx(metrics.average_final(fid))
        assert entry["forget_fid"] == pytest.approx(fid[1, 0] - fid[0, 0])
        spread = np.array(cell["R"]["diversity"], dtype=float)  # motion kept, as PCK is
        assert entry["forget_diversity"] == pytest.approx(spread[0, 0] - spread[1, 0])
    assert summary["cdiffgan"]["keeps"] == "inputs"
    assert summary["cdiffgan"]["mean"]["memory_bytes"] > 0
    assert summary["finetune"]["mean"]["memory_bytes"] == 0


def test_finished_cells_are_not_run_again(small_run, monkeypatch):
    out, result = small_run
    from personalize.agent import Agent

    def fail(*args, **kwargs):
        raise AssertionError("a finished cell was trained again")

    monkeypatch.setattr(Agent, "learn_speaker", fail)
    again = run_benchmark(BenchmarkConfig(**SMALL), out)
    assert _same(again["cells"], result["cells"])


def test_an_interrupted_cell_resumes_from_its_recorded_experiences(
    small_run, tmp_path, monkeypatch
):
    import shutil

    from personalize.agent import Agent

    out, result = small_run
    copy = tmp_path / "bench"
    shutil.copytree(out, copy)
    (copy / "cells" / "finetune" / "seed0.json").unlink()  # killed before the cell closed
    monkeypatch.setattr(Agent, "learn_speaker", lambda *a, **k: pytest.fail("retrained"))
    again = run_benchmark(BenchmarkConfig(**SMALL), copy, report=False)
    assert _same(again["cells"][0]["R"], result["cells"][0]["R"])


def test_a_different_configuration_is_refused(small_run):
    out, _ = small_run
    with pytest.raises(ConfigError, match="another configuration"):
        run_benchmark(BenchmarkConfig(**{**SMALL, "iterations": 9}), out)


def test_a_run_can_be_reported_for_a_subset_of_its_strategies(small_run, monkeypatch):
    out, result = small_run
    from personalize.agent import Agent

    monkeypatch.setattr(Agent, "learn_speaker", lambda *a, **k: pytest.fail("retrained"))
    first = SMALL["strategies"][0]
    again = run_benchmark(BenchmarkConfig(**{**SMALL, "strategies": [first]}), out, report=False)
    assert [c["strategy"] for c in again["cells"]] == [first]
    assert _same(again["cells"][0]["R"], result["cells"][0]["R"])


def test_adapter_speakers_are_scored_through_their_adapters(small_run):
    from personalize.agent import Agent
    from personalize.benchmark.protocol import load_benchmark_data
    from personalize.continual import Task, score_learned
    from personalize.evaluation import evaluate_model

    out, _ = small_run
    data = load_benchmark_data(BenchmarkConfig(**SMALL))
    agent = Agent.load(out / "source")
    agent.path = None
    (name, train, test), *_ = data.targets
    agent.learn_speaker(name, train.subset(minutes=1, seed=0), "adapter", iterations=20, lr=1e-2)
    row, _ = score_learned(agent, [Task(name, train, test)], 1)
    assert row["pck"][0] == pytest.approx(agent.evaluate(test, speaker=name)["pck"])
    # The same style row through the shared weights alone scores differently.
    shared = evaluate_model(agent.model, agent.stats, test, agent.registry.get(name).row)
    assert row["l1"][0] != pytest.approx(shared["l1"])


def test_finished_only_reports_the_finished_cells_and_trains_nothing(small_run, monkeypatch):
    out, result = small_run
    from personalize.agent import Agent

    monkeypatch.setattr(Agent, "learn_speaker", lambda *a, **k: pytest.fail("trained"))
    monkeypatch.setattr(Agent, "pretrain", lambda *a, **k: pytest.fail("pretrained"))
    wider = {**SMALL, "seeds": [0, 1]}  # seed 1 was never run
    again = run_benchmark(BenchmarkConfig(**wider), out, finished_only=True, report=False)
    assert [(c["strategy"], c["seed"]) for c in again["cells"]] == [
        ("finetune", 0), ("cdiffgan", 0)
    ]  # fmt: skip
    assert again["config"]["seeds"] == [0]
    assert _same(again["cells"], result["cells"])
    with pytest.raises(ConfigError, match="no finished cell"):
        run_benchmark(BenchmarkConfig(**{**SMALL, "seeds": [5]}), out, finished_only=True)


def test_runs_saved_before_the_holdout_setting_resume_only_with_its_old_value(tmp_path):
    import json as _json

    config = BenchmarkConfig(**SMALL)
    saved = config.model_dump(mode="json")
    del saved["holdout"]  # the config.json of a run made before the setting existed
    (tmp_path / "config.json").write_text(_json.dumps(saved))
    with pytest.raises(ConfigError, match="another configuration"):
        run_benchmark(config, tmp_path, finished_only=True)  # holdout 0 ≠ the old 0.2
    with pytest.raises(ConfigError, match="no finished cell"):  # accepted, nothing finished yet
        run_benchmark(BenchmarkConfig(**{**SMALL, "holdout": 0.2}), tmp_path, finished_only=True)


def test_motion_matching_changes_the_scores_and_not_the_training(small_run, tmp_path):
    out, result = small_run
    config = BenchmarkConfig(**{**SMALL, "strategies": ["finetune"], "match_motion": 8})
    matched = run_benchmark(config, tmp_path)
    plain = next(c for c in result["cells"] if c["strategy"] == "finetune")
    cell = matched["cells"][0]
    plain_steps = json.loads((out / "cells" / "finetune" / "seed0" / "steps.json").read_text())
    steps = json.loads((tmp_path / "cells" / "finetune" / "seed0" / "steps.json").read_text())
    assert [s["losses"] for s in steps] == [s["losses"] for s in plain_steps]  # same training
    assert not _same(cell["R"]["pck"], plain["R"]["pck"])  # other poses scored
    assert "scored after motion matching (8-frame segments" in (tmp_path / "report.md").read_text()
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["match_motion"] == 8 and saved["match_audio_weight"] == DEFAULT_AUDIO_WEIGHT

    # bench/bench_rematch.py makes the same scores from the unmatched run's saved poses
    rematch = _bench_module("bench_rematch")
    again = rematch.rematch_run(out, tmp_path / "rematched", 8, DEFAULT_AUDIO_WEIGHT, ["finetune"])
    assert _same(again["cells"][0]["R"], cell["R"])
    report = json.loads((tmp_path / "rematched" / "report.json").read_text())
    assert report["config"]["match_motion"] == 8 and _same(report["cells"][0]["R"], cell["R"])
    # the matched source stands beside matched scores, the same in both
    base = json.loads((tmp_path / "baselines" / "seed0.json").read_text())
    again_base = json.loads((tmp_path / "rematched" / "baselines" / "seed0.json").read_text())
    plain_base = json.loads((out / "baselines" / "seed0.json").read_text())
    for name in ("oliver", "maher"):
        matched_source = base["scores"][name]["source_matched"]
        assert matched_source == pytest.approx(again_base["scores"][name]["source_matched"])
        assert matched_source["fid"] != pytest.approx(base["scores"][name]["source"]["fid"])
        assert "source_matched" not in plain_base["scores"][name]
    assert "*source_matched* (baseline)" in (tmp_path / "report.md").read_text()
    with pytest.raises(SystemExit, match="scored after matching already"):
        rematch.rematch_run(tmp_path, tmp_path / "twice")
    del saved["match_motion"]  # a run made before the setting existed: matching was off
    (tmp_path / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="another configuration"):
        run_benchmark(config, tmp_path, finished_only=True)
    with pytest.raises(ValueError, match="greater than or equal to 2"):
        BenchmarkConfig(match_motion=1)


def test_matching_records_its_speech_weight_and_old_runs_read_as_poses_only():
    from personalize.benchmark.protocol import _shared

    assert BenchmarkConfig(match_motion=10).match_audio_weight == DEFAULT_AUDIO_WEIGHT
    assert BenchmarkConfig(match_motion=10, match_audio_weight=0).match_audio_weight == 0
    assert BenchmarkConfig().match_audio_weight is None  # no matching, no weight
    with pytest.raises(ValueError, match="set match_motion"):
        BenchmarkConfig(match_audio_weight=0.5)
    old = BenchmarkConfig(match_motion=10, match_audio_weight=0).model_dump(mode="json")
    del old["match_audio_weight"]  # saved before the speech term existed
    assert _shared(old) == _shared(
        BenchmarkConfig(match_motion=10, match_audio_weight=0).model_dump(mode="json")
    )
    assert _shared(old) != _shared(BenchmarkConfig(match_motion=10).model_dump(mode="json"))


def test_cells_run_in_parallel_workers_give_the_same_records(small_run, tmp_path):
    import shutil

    out, result = small_run
    shutil.copytree(out / "source", tmp_path / "source")  # the same source model, not retrained
    (tmp_path / "config.json").write_text((out / "config.json").read_text())
    again = run_benchmark(BenchmarkConfig(**SMALL), tmp_path, report=False, workers=2)
    assert [(c["strategy"], c["seed"]) for c in again["cells"]] == [
        (c["strategy"], c["seed"]) for c in result["cells"]
    ]
    for mine, theirs in zip(again["cells"], result["cells"], strict=True):
        for key in ("pck", "l1"):
            # Workers get their share of the threads, so float rounding differs and a few
            # keypoints near PCK's threshold may flip (measured: 0.0017 at most).
            np.testing.assert_allclose(mine["R"][key], theirs["R"][key], rtol=1e-2, atol=1e-2)


def test_baselines_are_recorded_once_per_seed_and_reported_beside_the_strategies(small_run):
    from personalize.agent import Agent
    from personalize.baselines import baseline_scores
    from personalize.benchmark.protocol import load_benchmark_data
    from personalize.evaluation import SCORE_KEYS

    out, result = small_run
    assert Agent.load(out / "source").memory == {}  # the published protocol keeps nothing
    (record,) = result["baselines"]
    assert record == json.loads((out / "baselines" / "seed0.json").read_text())
    assert record["seed"] == 0 and record["speakers"] == ["oliver", "maher"]
    data = load_benchmark_data(BenchmarkConfig(**SMALL))
    source = Agent.load(out / "source")
    name, train, test = data.targets[1]
    expected = baseline_scores(train.subset(minutes=2.0, seed=0), test, source.stats, source)
    assert _same(record["scores"][name], expected)  # the seed's subset, the source model
    for scores in record["scores"].values():
        for which in ("median", "retrieval", "source"):
            assert set(scores[which]) == set(SCORE_KEYS)
    for cell in result["cells"]:
        assert {"bc", "diversity", "grounding_pck", "grounding_bc"} <= set(cell["R"])
    md = (out / "report.md").read_text()
    for row in ("median", "retrieval", "source"):
        assert md.count(f"| *{row}* (baseline) |") == 5  # the main table and 4 per-speaker ones
    assert md.count("| *truth* (baseline) |") == 3  # the truth has only BC and grounding gaps
    assert "final BC" in md and "grounding PCK" in md
    report = json.loads((out / "report.json").read_text())
    assert report["baseline_summary"]["median"]["mean"]["final_pck"] == pytest.approx(
        np.mean([s["median"]["pck"] for s in record["scores"].values()])
    )


def test_records_of_older_runs_report_with_blank_cells(small_run, tmp_path):
    import copy

    from personalize.benchmark.report import markdown_table, summarize_baselines, write_report

    _, result = small_run
    old = copy.deepcopy(result)
    old.pop("baselines")  # runs before issue 11: no baselines and four R matrices
    for cell in old["cells"]:
        cell["R"] = {k: cell["R"][k] for k in ("pck", "fid", "l1", "w1_speed")}
    summary = summarize(old)
    assert "final_bc" not in summary["finetune"]["mean"]
    assert summarize_baselines(old) == {}
    table = markdown_table(summary, 2.0, summarize_baselines(old))
    assert "(baseline)" not in table and "| finetune | 1 |" in table
    mixed = copy.deepcopy(result)  # one seed recorded before, one after: averaged where present
    mixed["cells"].append({**old["cells"][0], "seed": 1})
    assert summarize(mixed)["finetune"]["mean"]["final_bc"] == pytest.approx(
        summarize(result)["finetune"]["mean"]["final_bc"]
    )
    write_report(old, tmp_path)  # no crash, no data: no plots of poses
    assert "| finetune |" in (tmp_path / "report.md").read_text()


def test_one_seed_reports_means_without_a_spread_two_seeds_with_one(small_run):
    import copy

    from personalize.benchmark.report import markdown_table, per_speaker_table

    _, result = small_run
    one = markdown_table(summarize(result), 2.0)
    assert "±" not in one  # one seed: its spread is unknown, not 0
    assert "±" not in per_speaker_table(result, "pck", "PCK", ".3f")
    two = copy.deepcopy(result)
    two["cells"].append({**copy.deepcopy(result["cells"][0]), "seed": 1})
    finetune = next(line for line in markdown_table(summarize(two), 2.0).splitlines()
                    if line.startswith("| finetune |"))  # fmt: skip
    assert "| finetune | 2 |" in finetune and " ± 0.000 |" in finetune
    assert "±" in per_speaker_table(two, "pck", "PCK", ".3f")


def test_the_source_folder_records_its_key_and_refuses_another(small_run, tmp_path):
    import shutil

    from personalize.benchmark.protocol import _source_agent, load_benchmark_data, source_key
    from personalize.source_cache import KEY_FILE, read_key

    out, _ = small_run
    config = BenchmarkConfig(**SMALL)
    assert read_key(out / "source") == source_key(config).to_json()
    shutil.copytree(out / "source", tmp_path / "source")
    other = BenchmarkConfig(**{**SMALL, "corpus_seed": 1})
    with pytest.raises(ConfigError, match="other settings"):
        _source_agent(other, load_benchmark_data(config), tmp_path, progress=False)
    (tmp_path / "source" / KEY_FILE).unlink()  # a run made before the key was recorded
    agent = _source_agent(config, load_benchmark_data(config), tmp_path, progress=False)
    assert agent.history == _source_agent(config, None, out, progress=False).history


def test_cells_start_seed_by_seed_and_longest_first():
    from personalize.benchmark.protocol import CELL_SECONDS, cell_order

    order = cell_order(["adapter", "finetune", "mergan-ra", "my-plugin"], [0, 1])
    # a strategy without a measurement counts as the longest; then mergan-ra, finetune, adapter
    expected = ["my-plugin", "mergan-ra", "finetune", "adapter"]
    assert order == [(s, 0) for s in expected] + [(s, 1) for s in expected]
    assert CELL_SECONDS["mergan-ra"] > CELL_SECONDS["finetune"] > CELL_SECONDS["adapter"]
    # every built-in strategy of the default run has a measurement
    assert set(BenchmarkConfig().strategies) <= set(CELL_SECONDS)
    # equal costs (here: none measured) keep the configured order
    assert cell_order(["b", "a"], [3]) == [("b", 3), ("a", 3)]
