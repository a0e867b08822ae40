"""Every ```console block of the README, run in order in one scratch folder exactly as written, as
a pip user would type them (blocks marked ``<!-- readme-console: skip (why) -->`` left out: network
installs and multi-GPU runs). Each command must exit with status 0 and leave no traceback."""

import os
import re
import shutil
import subprocess
import sys

import pytest
from readme_code import README, SKIP, readme_console

pytest.importorskip("torch")
pytest.importorskip("pyrender")
# The skipped blocks, by their first command: each needs what no test machine has.
SKIPPED = ("pip install torch --index-url https://download.pytorch.org/whl/cpu",
           "torchrun --standalone --nproc-per-node 8 $(which fxh-train) prepared/ -o runs/fxh --batch-size 2 "
           "--precision bf16",
           "torchrun --nnodes 2 --node-rank 0 --nproc-per-node 8 --rdzv-backend c10d --rdzv-endpoint node0:29400")
COMMAND_TIMEOUT_S = 900


def test_only_the_listed_blocks_are_skipped():
    with open(README, encoding="utf-8") as f:
        text = f.read()
    marked = re.findall(re.escape(SKIP) + r"[^\n]*\n```console\n\$ ([^\n]*)", text)
    assert [m.rstrip(" \\") for m in marked] == list(SKIPPED)


@pytest.mark.slow
def test_every_console_block_of_the_readme_runs_in_order(tmp_path):
    blocks = readme_console()
    commands = [c for _, cs in blocks for c in cs]
    assert commands[0].startswith("fxh-data synth demo/corpus") and len(commands) >= 20
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PATH": os.path.dirname(sys.executable) + os.pathsep
           + os.environ.get("PATH", "")}
    assert shutil.which("fxh-data", path=env["PATH"])
    for line, block in blocks:
        for command in block:
            r = subprocess.run(["bash", "-c", command], cwd=tmp_path, env=env, capture_output=True, text=True,
                               timeout=COMMAND_TIMEOUT_S)
            assert r.returncode == 0 and "Traceback" not in r.stderr, (
                f"README.md:{line}: $ {command}\n-> exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    for made in ("demo/predicted/speech.npy", "demo/predicted/F2_79.npy", "demo/preview/F2_79.mp4",
                 "demo/FaceXHuBERT/BIWI/templates_scaled.pkl", "prepared_voca_ff/manifest.json", "out/happy.npy"):
        assert os.path.isfile(tmp_path / made), made
