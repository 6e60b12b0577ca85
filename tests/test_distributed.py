"""Distributed pretraining matches one process (SPEC 8).

Two gloo CPU processes launched by torchrun pretrain on a tiny synthetic speaker with global
batch 8. Two properties are checked:

* **Every step is the one-process step.** At each iteration, before the distributed step runs,
  the one-process step on the whole global batch is computed at the same weights (same sampler
  state, no optimizer step); the gradients DDP averages across the two shards must equal it up
  to float noise, for D and G steps alike, and both ranks must hold identical weights.
* **The saved model is the one-process model.** The real entry point
  (``python -m torch.distributed.run -m personalize.distributed``) must write the weights a
  single process writes with the same seed and global batch, and not those of another seed.

Why not compare long trajectories at the default learning rate: the generator is piecewise
linear (LeakyReLU), so a float-rounding difference of ~1e-7 occasionally moves an activation
across zero, which changes a whole layer's gradient by ~1 %; Adam turns that into weight
differences of order lr (5e-4) within a few steps. Two *single-process* runs with different
thread counts diverge the same way, so this is float noise, not a DDP difference. The end-to-end
comparison therefore uses a learning rate small enough (1e-6) that such noise stays far below
the tolerance, while the per-step check above runs at the default rate.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from personalize.distributed import RESULT_NAME, main
from personalize.model import GestureModel

REPO_ROOT = Path(__file__).resolve().parents[1]
DATA = ["--source-minutes", "0.5", "--batch-size", "8"]
TOLERANCE = 1e-4

# Run under torchrun: wraps GanLoop's steps so that each distributed step is preceded by the
# one-process step on the same global batch at the same weights, and compares the gradients.
STEP_CHECKER = r"""
import json, sys
import torch
import personalize.training as T
from personalize.distributed import main

report = sys.argv[1]
records = []
orig_d, orig_g, orig_clip = T.GanLoop.d_step, T.GanLoop.g_step, T.GanLoop._clip_and_step


def checked(step, kind):
    def run(self, batch):
        state = self.sampler.get_state()
        saved = self.dist, self.g_module, self.c_module
        self.dist, self.g_module, self.c_module = T.Distributed(), self.generator, self.critics
        self._capture = True
        try:
            step(self, batch)  # one process, whole global batch, gradients only
        finally:
            self.dist, self.g_module, self.c_module = saved
            self._capture = False
            self.sampler.set_state(state)
        self._kind = kind
        return step(self, batch)  # the real distributed step
    return run


def clip(self, params, opt, *rest):  # rest: the step's name ("D" or "G")
    params = list(params)
    grads = [torch.zeros_like(p) if p.grad is None else p.grad.detach().clone() for p in params]
    if self._capture:
        self._expected = grads
        return 0.0
    flat_e = torch.cat([g.flatten() for g in self._expected]).double()
    flat_d = torch.cat([g.flatten() for g in grads]).double()
    rel = float((flat_e - flat_d).norm() / flat_e.norm().clamp_min(1e-30))
    out = orig_clip(self, params, opt, *rest)
    digest = float(sum(p.detach().double().sum() for p in self.model.parameters()))
    records.append({"iteration": self.iteration, "kind": self._kind, "rel": rel,
                    "digest": digest, "rank": self.dist.rank})
    return out


T.GanLoop.d_step = checked(orig_d, "d")
T.GanLoop.g_step = checked(orig_g, "g")
T.GanLoop._clip_and_step = clip
T.GanLoop._capture = False
code = main(sys.argv[2:])
rank = records[0]["rank"] if records else 0
with open(f"{report}.{rank}.json", "w") as f:
    json.dump(records, f)
sys.exit(code)
"""


def _env() -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO_ROOT)}
    for key in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    return env


def _torchrun(*args: str) -> None:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--standalone",
           *args]  # fmt: skip
    proc = subprocess.run(
        cmd, env=_env(), cwd=REPO_ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def _weights(folder: Path) -> dict[str, torch.Tensor]:
    return load_file(str(folder / "model.safetensors"))


def _mean_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    total = sum(float((a[k].double() - b[k].double()).abs().sum()) for k in a)
    return total / sum(a[k].numel() for k in a)


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


@pytest.fixture(scope="module")
def step_records(tmp_path_factory) -> list[list[dict]]:
    root = tmp_path_factory.mktemp("ddp_steps")
    script = root / "check_steps.py"
    script.write_text(STEP_CHECKER)
    report = root / "report"
    _torchrun(str(script), str(report), *DATA, "--iterations", "8", "--out", str(root / "m"))
    return [json.loads(Path(f"{report}.{rank}.json").read_text()) for rank in (0, 1)]


def test_every_distributed_step_is_the_one_process_step(step_records):
    rank0, rank1 = step_records
    assert len(rank0) == len(rank1) == 8
    assert {r["kind"] for r in rank0} == {"d", "g"}
    for record in rank0 + rank1:
        assert record["rel"] < TOLERANCE, record
    # The replicas never drift apart: identical weights after every step.
    assert [r["digest"] for r in rank0] == [r["digest"] for r in rank1]


def _single(out: Path, *extra: str) -> Path:
    assert main([*DATA, *extra, "--out", str(out)]) == 0
    return out


END_TO_END = ["--iterations", "6", "--lr", "1e-6"]


@pytest.fixture(scope="module")
def ddp_model(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ddp") / "seed0"
    _torchrun("-m", "personalize.distributed", *DATA, *END_TO_END, "--seed", "0",
              "--out", str(out))  # fmt: skip
    return out


def test_saved_model_matches_one_process(ddp_model: Path, tmp_path: Path):
    one = _single(tmp_path / "seed0", *END_TO_END, "--seed", "0")
    ddp_result = json.loads((ddp_model / RESULT_NAME).read_text())
    one_result = json.loads((one / RESULT_NAME).read_text())
    assert ddp_result["world_size"] == 2 and one_result["world_size"] == 1
    assert ddp_result["d_steps"] > 0 and ddp_result["g_steps"] > 0
    assert (ddp_result["d_steps"], ddp_result["g_steps"]) == (
        one_result["d_steps"], one_result["g_steps"],
    )  # fmt: skip
    ddp_w, one_w = _weights(ddp_model), _weights(one)
    diff = _max_diff(ddp_w, one_w)
    assert diff < TOLERANCE, f"DDP and single-process weights differ by {diff:.3g}"
    # The weights did train: the comparison is not between two copies of the initialization.
    # (Mean, not max: Adam turns float noise in near-zero gradients into steps of up to lr, so
    # a few parameters can differ between DDP and one process by as much as they moved.)
    init = _weights(_single(tmp_path / "init", "--iterations", "0", "--seed", "0"))
    moved, noise = _mean_diff(ddp_w, init), _mean_diff(ddp_w, one_w)
    assert moved > 10 * noise, (moved, noise)
    other = _single(tmp_path / "seed1", *END_TO_END, "--seed", "1")
    assert _max_diff(_weights(other), one_w) > 100 * TOLERANCE


def test_saved_model_loads(ddp_model: Path):
    model, stats = GestureModel.from_pretrained(ddp_model, device="cpu")
    assert stats is not None and model.num_speakers == 1
    assert not model.training


def test_bad_arguments_are_one_clear_error(tmp_path: Path, capsys):
    assert main(["--out", str(tmp_path / "x"), "--set", "hidden"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "KEY=VALUE" in err and err.count("\n") == 1
    assert main(["--out", str(tmp_path / "x"), *DATA, "--preset", "gpu-huge"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "unknown preset" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_usage_errors_and_help_are_the_cli_s(tmp_path: Path, capsys):
    # Usage errors exit 2 before anything runs, as argparse's did; --help exits 0.
    assert main([*DATA]) == 2
    assert "--out" in capsys.readouterr().err
    both = ["--out", str(tmp_path / "x"), "--data", str(tmp_path), "--synthetic-seed", "1"]
    assert main(both) == 2
    assert "not allowed with --data" in capsys.readouterr().err
    assert main(["--help"]) == 0
    assert "KEY=VALUE" in capsys.readouterr().out
