"""docs/API.md and the README stay true: their python blocks run, their command lines parse."""

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # trains one tiny iteration and runs one tiny course evaluation


def _blocks(path: Path, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def test_api_doc_python_blocks_run_in_order(tmp_path, monkeypatch, one_torch_thread):
    blocks = _blocks(ROOT / "docs" / "API.md", "python")
    assert len(blocks) >= 12
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/API.md python block {i}", "exec"), namespace)


def _robot_side(tmp_path: Path) -> dict:
    """What the README's deployment block takes from the robot stack: ``policy.onnx`` in the working
    directory (an untrained checkpoint, exported) and one set of readings of a G1 standing on flat
    ground; ``send_pd_targets`` checks what it is sent."""
    from glad_rl.deploy import export_policy
    from glad_rl.envs.robots import g1
    from glad_rl.training import build_trainer, small_demo_config

    trainer = build_trainer(small_demo_config(num_envs=1, out=str(tmp_path / "run")))
    export_policy(trainer.save(), tmp_path / "policy.onnx")
    trainer.env.close()
    grid = np.asarray(json.loads((tmp_path / "policy.json").read_text())["map"]["grid_xy"], np.float32)
    sent = []

    def send_pd_targets(targets, gains):
        assert np.asarray(targets).shape == (g1.NUM_JOINTS,) and np.isfinite(targets).all()
        sent.append(gains)

    return {"base_quat_wxyz": np.array([1.0, 0, 0, 0]), "base_ang_vel_b": np.zeros(3),
            "joint_pos": np.asarray(g1.STAND_JOINT_POS), "joint_vel": np.zeros(g1.NUM_JOINTS),
            "vx": 0.5, "yaw_rate": 0.0, "send_pd_targets": send_pd_targets, "sent": sent,
            "map_33x21x3": np.concatenate((grid, np.full((*grid.shape[:2], 1), -0.75, np.float32)), -1)}


@pytest.mark.parametrize("doc", ["README.md", "docs/USAGE.md"])
def test_readme_python_blocks_run(doc, tmp_path, monkeypatch, one_torch_thread):
    """Run from a clone's root, as a reader would: the shipped checkpoints/ is there."""
    (tmp_path / "checkpoints").symlink_to(ROOT / "checkpoints")
    monkeypatch.chdir(tmp_path)
    blocks = _blocks(ROOT / doc, "python")
    assert len(blocks) >= 2
    for i, code in enumerate(blocks):
        namespace = _robot_side(tmp_path) if "policy.onnx" in code else {}
        exec(compile(code, f"{doc} python block {i}", "exec"), namespace)
        if "PolicyRunner" in code:
            assert len(namespace["sent"]) == 1  # the block ran one control step
        if "rehearse(" in code:
            assert not namespace["result"].fell  # the shipped policy, used for what it does: it stands


def test_api_doc_command_lines_parse(load_script):
    lines = [line for block in _blocks(ROOT / "docs" / "API.md", "bash") for line in block.splitlines()]
    assert lines
    for line in lines:
        words = shlex.split(line)
        assert words[0] == "python", line
        # argparse exits (SystemExit) on an unknown or malformed flag
        load_script(words[1]).parse_args(words[2:])


def test_readme_install_gets_the_cpu_wheel_and_names_the_gpu_line():
    """Plain ``pip install torch`` on Linux resolves to the CUDA build (several GB of CUDA wheels)."""
    readme = (ROOT / "README.md").read_text()
    ci_pin = re.search(r"pip install -q (?:-c constraints\.txt )?(torch==\S+)",
                       (ROOT / ".ci" / "run").read_text()).group(1)
    setup = readme[readme.index("## Set up"):readme.index("## Test")]
    assert f"pip install {ci_pin} --index-url https://download.pytorch.org/whl/cpu" in setup
    assert f"`pip install {ci_pin}` (the CUDA build)" in setup
