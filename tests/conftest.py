import os

# Keep the 2-core CI machine responsive: torch intra-op threads compete with MuJoCo threads.
os.environ.setdefault("OMP_NUM_THREADS", "2")
