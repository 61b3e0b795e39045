"""Training on several processes: each rank computes its share of the same global batch, and N ranks take the
steps one process takes (`training.distributed`)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from mcm_ldm_core.commands.train import train
from mcm_ldm_core.config import load_config
from mcm_ldm_core.data import Dataset
from mcm_ldm_core.training import TrainingError
from mcm_ldm_core.training.distributed import Ranks, check_stage
from mcm_ldm_core.training.registry import build_stage
from mcm_ldm_core.training.loop import RunFolder
from mcm_ldm_core.windows import ClipWindows, Labels
from tests.mcm_ldm_core.test_training import write_synthetic_dataset

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def synthetic_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("synthetic") / "dataset")


def test_ranks_split_a_batch_into_disjoint_shares_that_make_it_whole() -> None:
    for world in (1, 2, 4):
        rows = [np.arange(16)[Ranks(rank, world).rows(16)] for rank in range(world)]
        assert np.array_equal(np.concatenate(rows), np.arange(16))  # disjoint, in order, the whole batch
    with pytest.raises(TrainingError, match="does not divide among 3 processes"):
        Ranks(0, 3).rows(16)
    with pytest.raises(TrainingError, match="style stage trains in one process"):
        check_stage("style", Ranks(0, 2))
    check_stage("style", Ranks())  # one process: every stage


@pytest.mark.parametrize("stage_name", ["vae", "classifier"])
def test_the_shares_losses_average_to_the_single_process_loss(synthetic_data: Path, tmp_path: Path,
                                                              stage_name: str) -> None:  # fmt: skip
    """The same draws (windows and noise) on every rank: the mean of the shares' losses is the whole batch's."""
    from mcm_ldm_core.evaluation.config import load_eval_config

    cfg = load_config("tiny") if stage_name == "vae" else load_eval_config("eval")
    dataset = Dataset.load(synthetic_data)
    clips = dataset.split("train")
    windows = ClipWindows.from_dataset(dataset, clips, cfg.window, Labels.of(clips))
    torch.manual_seed(0)
    stage = build_stage(stage_name, cfg, windows, windows, dataset.normalizer, RunFolder(tmp_path), torch.device("cpu"))
    stage.trainable.eval()  # no dropout: its masks are drawn per process (equal only in distribution)

    def loss(rows: slice) -> float:
        stage.rows = rows
        generator = torch.Generator().manual_seed(5)
        with torch.no_grad():
            return float(stage.loss(np.random.default_rng(5), generator)[0])

    whole = loss(slice(None))
    shares = [loss(Ranks(rank, 2).rows(stage.batch_size)) for rank in range(2)]
    assert np.mean(shares) == pytest.approx(whole, rel=1e-5)
    assert shares[0] != pytest.approx(shares[1])  # the shares are different rows


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_two_gloo_processes_train_as_one_and_resume_on_one(synthetic_data: Path, tmp_path: Path) -> None:
    """torchrun with 2 CPU processes (gloo) for 3 steps of the tiny VAE ends within 1e-5 of one process on the same
    global batch; its checkpoint resumes in one process and ends where 5 single-process steps end."""
    common = dict(data=synthetic_data, device="cpu", tiny=True, progress=False, log=lambda *_: None)
    train("vae", out=tmp_path / "one", max_steps=3, **common)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO_ROOT)}
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                           "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), "-m", "mcm_ldm_core",
                           "train", "vae", "--tiny", "--data", str(synthetic_data), "--out", str(tmp_path / "two"),
                           "--max-steps", "3", "--device", "cpu"],
                          env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    one, two = (load_file(str(tmp_path / run / "vae.safetensors")) for run in ("one", "two"))
    assert one.keys() == two.keys()
    for key in one:
        torch.testing.assert_close(two[key], one[key], atol=1e-5, rtol=0)
    train("vae", out=tmp_path / "two", max_steps=5, resume=True, **common)
    train("vae", out=tmp_path / "five", max_steps=5, **common)
    resumed, straight = (load_file(str(tmp_path / run / "vae.safetensors")) for run in ("two", "five"))
    for key in straight:
        torch.testing.assert_close(resumed[key], straight[key], atol=1e-5, rtol=0)
