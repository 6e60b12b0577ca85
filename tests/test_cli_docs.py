"""docs/cli.md's examples run as written (at smoke size), so the CLI doc cannot drift silently.

Every command of the doc's ```console blocks (``$ `` lines) and ```bash blocks is either in
``RUN`` (executed in order through typer's CliRunner, in a fresh folder, as the doc's example
session) or in ``NOT_RUN`` with the reason; a new example in neither list fails
:func:`test_every_doc_example_is_run_or_listed`. What each run checks against the doc:

- the exit code: 1 where the doc's output is an ``error:`` line, else 0;
- the first output line, with every number masked (timings, scores and iteration counts
  differ at smoke size; the words, names and paths must not);
- for the commands in ``VERBATIM`` (deterministic output), every output line of the doc;
- for ``--json`` commands, that the doc's keys are all in the real JSON.

The synopsis block at the top of the doc is checked too: each of its commands exists and
knows every option the synopsis shows.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from personalize.cli import app
from personalize.progress import INTERVAL_ENV

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"

# Smoke size: the only changes made to the doc's commands before running them (each must still
# occur in the doc, so an edit there fails here instead of leaving a stale entry).
SMOKE = {
    "personalize pretrain agents/demo --data data --speaker lec_cosmic --iterations 300": (
        "--iterations 300",
        "--iterations 2",
    ),
    "personalize add-speaker agents/demo oliver --data data --minutes 2 --iterations 100": (
        "--iterations 100",
        "--iterations 2",
    ),
    "personalize add-speaker agents/demo maher --data data/maher/train --strategy replay "
    '--iterations 100 --license "CC BY 4.0, consent on file"': (
        "--iterations 100",
        "--iterations 2",
    ),
}

# The doc's example session, run in this order (each command as the doc writes it).
RUN = [
    "personalize synth data --seed 0 --source-minutes 6 --target-minutes 3 --test-minutes 1 "
    "--targets 2",
    "personalize pretrain agents/demo --data data --speaker lec_cosmic --iterations 300",
    "personalize add-speaker agents/demo oliver --data data --minutes 2 --iterations 100",
    "personalize add-speaker agents/demo maher --data data/maher/train --strategy replay "
    '--iterations 100 --license "CC BY 4.0, consent on file"',
    "personalize speakers agents/demo",
    "personalize history agents/demo",
    "personalize generate agents/demo --speaker maher --audio data/maher/test/clip_000.wav "
    "--out maher.npz --render maher.gif",
    "personalize render maher.npz maher_vs_truth.gif --truth data/maher/test/clip_000.npz",
    "personalize evaluate agents/demo --data data",
    "personalize evaluate agents/demo --data data --speaker oliver --json",
    "personalize forget agents/demo oliver",
    "personalize rollback agents/demo 3",
    "personalize generate agents/demo --speaker noah --audio data/maher/test/clip_000.wav "
    "--out x.npz",
    "personalize add-speaker agents/demo ytch_prof --data data",
    "personalize add-speaker agents/demo ../evil --data data",
]

# Commands whose whole output in the doc is deterministic and must appear line for line.
VERBATIM = {
    RUN[0],  # synth: the corpus table
    *RUN[6:8],  # generate, render: frame counts of the seeded data
    *RUN[10:],  # forget, rollback and the three errors
}

NOT_RUN = {
    "personalize add-speakers agents/demo --data data/new-speakers --workers 2": (
        "trains in two worker processes on a data/new-speakers folder the session does not "
        "make; tests/test_cli.py runs add-speakers with --workers 2 at smoke size"
    ),
    "torchrun --nproc_per_node 2 -m personalize.packs agents/demo --data data/new-speakers "
    "--packs shared/packs --merge": (
        "needs torchrun and two ranks; tests/test_distributed.py runs the ranks' packs"
    ),
}


def doc_examples() -> list[tuple[str, list[str]]]:
    """``(command, output lines)`` of every example in the doc's console and bash blocks.

    In a console block a command is a ``$ `` line (a trailing backslash continues it on the
    next line) and its output the lines up to the next command; in a bash block every line
    that is not blank or a comment is a command, without output.
    """
    text = DOC.read_text()
    examples: list[tuple[str, list[str]]] = []
    for kind, body in re.findall(r"```(console|bash)\n(.*?)```", text, flags=re.S):
        lines = body.splitlines()
        i = 0
        while i < len(lines):
            line = lines[i]
            if kind == "bash" and line.strip() and not line.lstrip().startswith("#"):
                command = line.strip()
            elif kind == "console" and line.startswith("$ "):
                command = line[2:].strip()
            else:
                if kind == "console" and examples and line.strip():
                    examples[-1][1].append(line.rstrip())
                i += 1
                continue
            while command.endswith("\\") and i + 1 < len(lines):
                i += 1
                command = command[:-1].rstrip() + " " + lines[i].strip()
            examples.append((command, []))
            i += 1
    return examples


def _masked(line: str) -> str:
    """``line`` with every number replaced by ``N`` (scores, timings, counts differ)."""
    return re.sub(r"\d+(?:\.\d+)?", "N", line.strip())


def test_every_doc_example_is_run_or_listed() -> None:
    commands = [command for command, _ in doc_examples()]
    assert commands, f"{DOC} has no console or bash examples"
    unknown = [c for c in commands if c not in RUN and c not in NOT_RUN]
    assert not unknown, (
        "docs/cli.md has examples this test neither runs nor lists; add each to RUN (it is "
        f"run) or NOT_RUN (with the reason) in {Path(__file__).name}: {unknown}"
    )
    stale = [c for c in [*RUN, *NOT_RUN, *SMOKE] if c not in commands]
    assert not stale, f"no longer in docs/cli.md (remove or update them here): {stale}"
    for command, (old, _) in SMOKE.items():
        assert old in command, f"smoke substitution {old!r} does not apply to {command!r}"


def test_doc_session_runs_as_written(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # the doc's relative paths: data/, agents/demo, maher.npz
    monkeypatch.setenv(INTERVAL_ENV, "3600")  # no plain progress line before the doc's first
    monkeypatch.setenv("COLUMNS", "80")
    outputs = dict(doc_examples())
    runner = CliRunner()
    for command in RUN:
        old, new = SMOKE.get(command, ("", ""))
        args = shlex.split(command.replace(old, new) if old else command)
        assert args[0] == "personalize", command
        result = runner.invoke(app, args[1:])
        expected = outputs[command]
        failing = bool(expected) and expected[0].startswith("error:")
        assert result.exit_code == (1 if failing else 0), f"$ {command}\n{result.output}"
        got = [line.rstrip() for line in result.output.splitlines() if line.strip()]
        assert got, f"$ {command} printed nothing"
        if expected:
            assert _masked(got[0]) == _masked(expected[0]), f"$ {command}\n{result.output}"
        if command.endswith("--json"):  # the doc's keys are still there (new ones may be)
            doc, real = json.loads("\n".join(expected)), json.loads(result.stdout)
            assert set(doc) <= set(real), f"$ {command}: {sorted(set(doc) - set(real))} gone"
            for name, scores in doc.get("scores", {}).items():
                assert set(scores) <= set(real["scores"][name]), f"$ {command}: {name}"
        if command in VERBATIM:
            missing = [line for line in expected if line not in got]
            assert not missing, f"$ {command}: the doc's lines {missing} not in\n{result.output}"
    assert (tmp_path / "maher.gif").is_file() and (tmp_path / "maher_vs_truth.gif").is_file()
    assert not (tmp_path / "x.npz").exists()  # the unknown speaker wrote nothing


def _synopsis() -> list[list[str]]:
    """The words of each line of the doc's first (synopsis) block, up to its description."""
    block = re.search(r"```\n(personalize .*?)```", DOC.read_text(), flags=re.S)
    assert block, "docs/cli.md has no synopsis block"
    return [re.split(r"\s{3,}", line.strip())[0].split() for line in block[1].splitlines()]


@pytest.mark.parametrize("words", _synopsis(), ids=lambda words: words[1])
def test_synopsis_commands_exist_with_their_options(words: list[str]) -> None:
    result = CliRunner().invoke(app, [words[1], "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    options = {m for word in words[2:] for m in re.findall(r"--[a-z][a-z-]*", word)}
    missing = sorted(o for o in options if o not in result.output)
    assert not missing, f"personalize {words[1]} --help lacks {missing}"
