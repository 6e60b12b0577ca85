"""The demo's plan, estimate, legend, source Δ and "what next" (issue 17), at smoke size.

The run without the estimate goes through the CLI, so it is also the CLI's end-to-end demo test.
"""

from __future__ import annotations

import io
import json
import random
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
import torch
from rich.console import Console
from typer.testing import CliRunner

from personalize import demo
from personalize.cli import app

SMOKE = dict(pretrain_iterations=10, iterations=4, strategy="finetune", cache=False)
"""The demo at smoke size (the source is pretrained, not loaded from a cache)."""


def run(out: Path, estimate: bool) -> tuple[dict, str]:
    """The smoke demo from the same global random state: (scores.json, what it printed)."""
    torch.manual_seed(0)
    np.random.seed(0)
    random.seed(0)
    text = io.StringIO()
    console = Console(file=text, width=100, highlight=False)
    result = demo.run_demo(out, console=console, progress=False, estimate=estimate, **SMOKE)
    return result, text.getvalue()


@pytest.fixture(scope="module")
def estimated(tmp_path_factory) -> tuple[Path, dict, str]:
    """The smoke demo with its estimate: (its folder, scores.json, its output)."""
    out = tmp_path_factory.mktemp("demo") / "with estimate"  # a space: the commands quote it
    return (out, *run(out, estimate=True))


@pytest.fixture(scope="module")
def unestimated(tmp_path_factory) -> tuple[Path, dict, str]:
    """The same demo without the estimate, through the CLI: (its folder, scores.json, stdout).

    ``--threads`` keeps this process's torch thread count, so the two runs compute alike.
    """
    out = tmp_path_factory.mktemp("demo") / "without"
    torch.manual_seed(0)
    np.random.seed(0)
    random.seed(0)
    args = ["--threads", torch.get_num_threads(), "demo", "--out", out, "--no-estimate",
            "--pretrain-iterations", SMOKE["pretrain_iterations"], "--iterations",
            SMOKE["iterations"], "--strategy", SMOKE["strategy"], "--no-cache"]  # fmt: skip
    done = CliRunner().invoke(app, [str(a) for a in args])
    assert done.exit_code == 0, done.output
    return out, json.loads((out / "scores.json").read_text()), done.stdout


def test_the_plan_and_the_estimate_come_before_training(estimated):
    _, result, text = estimated
    plan = text.index("Plan: corpus seed 0: source lec_cosmic")
    estimate = text.index("Estimated time on this machine: about ")
    assert plan < estimate < text.index("source model: pretrained 10 iterations")
    planned = (
        "pretrain 10 iterations (cpu preset)",
        "then learn oliver, maher, chemistry, ytch_prof in order",
        "strategy: finetune (requested), 4 iterations per speaker",
        "torch thread",
    )
    for needle in planned:
        assert needle in text[plan:estimate], needle
    assert re.search(r"measured \d+\.\d\d s per pretraining iteration", text)
    parts = result["estimate"]
    assert parts["total"] == pytest.approx(
        parts["pretraining"] + parts["learning"] + parts["scoring"] + parts["pictures"], abs=0.1
    )
    assert parts["pretraining"] > 0 and parts["learning"] > 0 and parts["actual"] > 0
    assert re.search(r"the plan took .+ \(estimated about .+\)", text)


def test_the_estimate_does_not_change_the_results(estimated, unestimated):
    """Weights, memory and every score are bit-identical with and without the estimate."""
    from personalize import Agent

    (out_a, a, _), (out_b, b, text_b) = estimated, unestimated
    assert "Estimated time" not in text_b and "estimate" not in b
    for key in ("R", "source", "baselines", "summary"):
        assert a[key] == b[key], key
    agent_a, agent_b = Agent.load(out_a / "agent"), Agent.load(out_b / "agent")
    weights_a, weights_b = agent_a.model.state_dict(), agent_b.model.state_dict()
    assert weights_a.keys() == weights_b.keys()
    for name, tensor in weights_a.items():
        assert torch.equal(tensor, weights_b[name]), name
    assert agent_a.memory.keys() == agent_b.memory.keys()
    for name, memory in agent_a.memory.items():
        for key, tensor in memory.tensors.items():
            assert np.array_equal(np.asarray(tensor), np.asarray(agent_b.memory[name].tensors[key]))


def test_the_cli_demo_writes_the_agent_scores_and_pictures(unestimated):
    """`personalize demo` end to end: every speaker with its baselines, the files, no overwrite."""
    from personalize import Agent

    out, scores, text = unestimated
    for name in ("oliver", "maher", "chemistry", "ytch_prof"):
        assert name in json.dumps(scores)
        assert {"median", "retrieval", "source"} <= set(scores["baselines"][name])
    assert "median" in text and "retrieval" in text
    assert {".gif", ".png", ".json"} <= {p.suffix for p in out.rglob("*") if p.is_file()}
    assert Agent.load(out / "agent").registry.names()[1:] == [
        "oliver", "maher", "chemistry", "ytch_prof"
    ]  # fmt: skip
    again = CliRunner().invoke(app, ["demo", "--out", str(out), "--no-cache"])
    assert again.exit_code == 1 and "--overwrite" in again.stderr


def test_the_agent_holds_every_speakers_final_scores(estimated):
    """`personalize speakers` shows the scores after the last experience, not learning time's."""
    from personalize import Agent

    out, result, _ = estimated
    agent = Agent.load(out / "agent")
    records = {s.name: s for s in agent.speakers}
    source = result["source"]["after_each_experience"][-1]
    src = records[result["source"]["name"]]
    assert src.scored_at is not None and src.metrics["pck"] == pytest.approx(source["pck"])
    for j, name in enumerate(result["speakers"]):
        assert records[name].scored_at is not None
        assert records[name].metrics["pck"] == pytest.approx(result["R"]["pck"][-1][j])


def test_the_estimate_puts_back_every_global_random_state():
    torch.manual_seed(1)
    np.random.seed(1)
    random.seed(1)
    expected = (torch.rand(3), np.random.rand(3), random.random())
    torch.manual_seed(1)
    np.random.seed(1)
    random.seed(1)
    with demo._random_state_kept():
        torch.rand(5), np.random.rand(5), random.random()
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]


def test_each_table_has_a_legend_and_the_source_a_delta(estimated):
    _, result, text = estimated
    legend = " ".join(text.split())  # the captions wrap
    assert legend.count("higher is better") == 4  # the legend, then a reminder under each table
    for needle in (
        "fraction of the joints within a tolerance of the truth (0-1, higher is better)",
        "Fréchet distance between the generated and the real pose-feature distributions",
        "(for the source: since pretraining)",
    ):
        assert needle in legend, needle
    source_rows = [line for line in text.splitlines() if line.startswith("lec_cosmic")]
    assert len(source_rows) == 4
    pretrained = result["source"]["pretrained"]
    for line, scores in zip(source_rows, result["source"]["after_each_experience"], strict=True):
        cells = line.split()
        assert cells[1] == "source"
        assert cells[3] == f"{scores['pck'] - pretrained['pck']:+.3f}"  # ΔPCK since pretraining
        assert cells[7] == f"{scores['fid'] - pretrained['fid']:+.1f}"  # ΔFID


def test_what_next_commands_run_on_the_demo_output(estimated):
    out, result, text = estimated
    block = text[text.index("What next:") :].splitlines()[1:]
    commands = [shlex.split(line) for line in block if line.startswith("  personalize ")]
    assert [c[1] for c in commands] == ["speakers", "generate", "render", "serve"]
    assert (out / result["speech"]).is_file()
    runner = CliRunner()
    for command in commands[:3]:  # serve would not return
        done = runner.invoke(app, command[1:])
        assert done.exit_code == 0, (command, done.output)
    assert (out / "ytch_prof.npz").is_file() and (out / "ytch_prof.gif").is_file()
    assert commands[3][2] == str(out / "agent")


def test_an_estimate_over_ten_minutes_says_so_and_what_helps():
    slow = demo.DemoEstimate(
        pretrain_per_iteration=0.9, learn_per_iteration=0.8, pretraining=900.0, learning=2000.0,
        scoring=60.0, pictures=demo.PICTURES_ALLOWANCE, measured_in=6.0,
    )  # fmt: skip
    load = "2 torch thread(s) on 2 core(s), load average 4.0"
    lines = demo._estimate_lines(slow, threads=2, busy=True, load=load)
    assert lines[0].startswith("Estimated time on this machine: about 50 min (measured 0.90 s")
    assert "over the demo's 10 min" in lines[1] and "seems busy (" + load in lines[1]
    assert "personalize --threads 1 demo" in lines[1] and "--iterations" in lines[1]
    one_thread = demo._estimate_lines(slow, threads=1, busy=False, load=load)[1]
    assert "--threads 1" not in one_thread and "busy" not in one_thread
    quick = demo.DemoEstimate(0.1, 0.1, 100.0, 200.0, 30.0, 15.0, 2.0)
    assert len(demo._estimate_lines(quick, threads=2, busy=True, load=load)) == 1


@pytest.mark.parametrize(
    ("seconds", "text"), [(0.2, "1 s"), (45, "45 s"), (420, "7 min"), (4800, "1 h 20 min")]
)
def test_durations_read_as_people_say_them(seconds, text):
    assert demo.duration(seconds) == text


def test_docs_quote_the_estimates_settings():
    text = " ".join((Path(__file__).parents[1] / "docs" / "cli.md").read_text().split())
    n = demo.PROBE_ITERATIONS
    assert f"from {n} pretraining and {n} learning iterations" in text
    assert f"a fixed {demo.PICTURES_ALLOWANCE:.0f} s allowance for the pictures" in text
    assert f"An estimate over {demo.TARGET_SECONDS / 60:.0f} minutes says so" in text
    assert f"{demo.SPEECH_SECONDS:.0f} s of the last speaker's held-out speech" in text
