"""How long ``--compile-math`` keeps a run from starting: the demo recipe with and without it.

    python benchmarks/compile_math_start.py --out runs/compile_math_start

Runs ``recipes/ppo_glad.py --iterations 2`` (the small CPU demo) four times in fresh processes: eager,
``--compile-math`` with an empty inductor cache (``TORCHINDUCTOR_CACHE_DIR`` a new folder), the same again
with that cache warm, eager again. For each it prints, from the launch: when the progress bar first shows
(the env is built, training starts; a compile of the reset graphs happens before it) and when the first
iteration is done, and the machine's load average at the start. The same in ``compile_math_start.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_glad.py"


def time_run(flags: list[str], env: dict[str, str]) -> dict[str, float | None]:
    """Seconds from launch to the bar's first frame (``0/2``), to iteration 1 (``1/2``) and to the exit."""
    out = Path(tempfile.mkdtemp(prefix="compile_math_")) / "run"
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(RECIPE), "--iterations", "2", "--out", str(out), *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    seen, marks = b"", {"training_starts_s": None, "iteration_1_s": None}
    while chunk := proc.stdout.read(1):  # the bar redraws with \r, not newlines: read byte by byte
        seen += chunk
        for key, pattern in (("training_starts_s", b" 0/2 "), ("iteration_1_s", b" 1/2 ")):
            if marks[key] is None and pattern in seen:
                marks[key] = time.perf_counter() - start
    proc.wait()
    return {**marks, "exit_s": time.perf_counter() - start, "returncode": proc.returncode}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="folder for compile_math_start.json")
    args = p.parse_args(argv)
    cache = {"TORCHINDUCTOR_CACHE_DIR": tempfile.mkdtemp(prefix="inductor_")}  # empty, then warm
    rows = []
    for name, flags, extra in (("eager", [], {}), ("compile_math, cold cache", ["--compile-math"], cache),
                               ("compile_math, warm cache", ["--compile-math"], cache), ("eager", [], {})):
        load = os.getloadavg()[0]
        row = {"run": name, "load_average": load, **time_run(flags, {**os.environ, **extra})}
        rows.append(row)
        print(f"{name:26s} load {load:4.1f}: training starts {row['training_starts_s']:5.1f} s, iteration 1 "
              f"done {row['iteration_1_s']:5.1f} s, exit {row['exit_s']:5.1f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "compile_math_start.json").write_text(json.dumps({"cpu_count": os.cpu_count(), "runs": rows},
                                                                 indent=2) + "\n")


if __name__ == "__main__":
    main()
