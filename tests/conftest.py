import importlib.util
import os
from pathlib import Path

# Keep the 2-core CI machine responsive: torch intra-op threads compete with MuJoCo threads. Set before
# torch is imported (OpenMP reads it once), for this process and the recipes the tests start.
os.environ.setdefault("OMP_NUM_THREADS", "2")

import pytest  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def one_torch_thread():
    """Two cores shared with MuJoCo's threads: torch's spinning intra-op threads slow PPO runs ~10x."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def forbid(monkeypatch):
    """``forbid(module, "name", ...)``: calling any named function fails the test (a refusal comes first)."""
    def apply(*pairs):
        def forbidden(*args, **kwargs):
            raise AssertionError("work started before the refusal")

        for owner, name in zip(pairs[::2], pairs[1::2], strict=True):
            monkeypatch.setattr(owner, name, forbidden)

    return apply


@pytest.fixture(scope="session")
def load_script():
    """``load_script("recipes/ppo_glad.py")``: a script of the repository imported as a module by path."""
    def load(relpath: str):
        spec = importlib.util.spec_from_file_location(Path(relpath).stem, ROOT / relpath)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="session")
def shipped_walk_export(tmp_path_factory):
    """``checkpoints/glad_s1_flat.pt`` exported once per session (ExportResult: .onnx + .json sidecar)."""
    from glad_rl.deploy import export_policy

    return export_policy(ROOT / "checkpoints" / "glad_s1_flat.pt",
                         tmp_path_factory.mktemp("walk") / "glad_s1_flat.onnx")


@pytest.fixture(scope="session")
def shipped_stand_export(tmp_path_factory):
    """``checkpoints/g1_stand_cpu.pt`` exported once per session (ExportResult: .onnx + .json sidecar)."""
    from glad_rl.deploy import export_policy

    return export_policy(ROOT / "checkpoints" / "g1_stand_cpu.pt",
                         tmp_path_factory.mktemp("stand") / "g1_stand_cpu.onnx")
