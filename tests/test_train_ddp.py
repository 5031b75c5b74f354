"""`oryon train` as two DDP processes (gloo on the CPU, launched like torchrun): preparation, logging,
checkpoint and export on rank zero only."""
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from oryon.data.paper_pairs import import_pairs
from paper_fixtures import write_oryon_data, write_tyol

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_training_writes_once(tmp_path):
    data = write_tyol(tmp_path / "tyol", shrink=4)
    import_pairs(write_oryon_data(tmp_path / "oryon_data.zip"), "tyol", data)
    out = tmp_path / "run"
    port = _free_port()
    cmd = [sys.executable, "-m", "oryon.cli", "train", str(data), "--out", str(out), "--split", "test",
           "--epochs", "1", "--set", "accelerator=cpu", "--set", "devices=2", "--set", "strategy=ddp",
           "--set", "batch_size=1", "--set", "num_matches=16"]
    procs = []
    for rank in (1, 0):  # rank one first: it must wait for rank zero's preparation
        env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "WORLD_SIZE": "2", "NODE_RANK": "0",
               "LOCAL_RANK": str(rank), "RANK": str(rank), "OMP_NUM_THREADS": "1"}
        procs.append((rank, subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    results = {}
    for rank, p in procs:
        stdout, stderr = p.communicate(timeout=600)
        results[rank] = (p.returncode, stdout, stderr)
    for rank, (rc, stdout, stderr) in results.items():
        assert rc == 0, f"rank {rank} failed:\n{stderr[-3000:]}"
    assert "wrote" in results[0][1] and "wrote" not in results[1][1]
    assert "encoding images" in results[0][2] and "encoding images" not in results[1][2]
    log = json.loads((out / "train_log.json").read_text())
    assert log["world_size"] == 2 and log["steps"] >= 1
    assert (out / "oryon-lite.safetensors").is_file() and (out / "last.ckpt").is_file()
    assert [p.name for p in (out / "logs").iterdir()] == ["version_0"]
    assert len(list((out / "cache").glob("prepared-*.json"))) == 1
