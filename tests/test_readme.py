"""The README's Python block runs as written (at smoke size), so it cannot drift from the API."""

from __future__ import annotations

import re
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]

# What the test changes in the block to make it fast: the corpus size and the schedules. Every
# replacement must apply, so a README edit that breaks one fails here instead of going stale.
SMOKE = {
    "synthetic.make_corpus(seed=0)": (
        "synthetic.make_corpus(seed=0, source_minutes=2.5, target_minutes=2.5, test_minutes=1.0)"
    ),
    'Agent.pretrain(corpus.source.train, preset="cpu")': (
        'Agent.pretrain(corpus.source.train, preset="cpu", iterations=4)'
    ),
    'strategy="cdiffgan"\n': 'strategy="cdiffgan", iterations=4, shift_steps=2\n',
}


def _python_block() -> str:
    text = (REPO_ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README.md has no ```python block"
    return blocks[0]


def test_readme_python_block_runs(tmp_path, monkeypatch, capsys) -> None:
    code = _python_block()
    for old, new in SMOKE.items():
        assert old in code, f"README's Python block no longer contains {old!r}"
        code = code.replace(old, new)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out
    assert "'median'" in printed and "'model'" in printed  # the score table beside baselines
    assert (tmp_path / "talk.wav").is_file()
    assert (tmp_path / "agents" / "demo" / "manifest.json").is_file()
