"""SAC expert training speed per backend (SBX vs stable-baselines3) on the MuJoCo families.

Usage: python bench/experts/sac_speed.py [--envs hopper-param walker-param ant-dir] [--steps 6000] [--threads 1]

Each (env, backend) trains `--steps` steps from scratch (the first 1000 random, then one gradient
step per env step, batch 256, 128x128 as the shipped experts) in a fresh process, so JAX's
thread settings apply; the rate is of the steps after the random warm-up.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

CHILD = """
import json, sys, time
from metadiffuser.experts.sac import default_expert_config, train_expert
import dataclasses
env, backend, steps, threads, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
sac = dict(algo="sac", hidden=(128, 128), critic_hidden=(), lr=3e-4)  # the SAC of the shipped experts, whatever the family's default learner
cfg = dataclasses.replace(default_expert_config(env), backend=backend, **sac, steps=steps, learning_starts=1000, eval_every=10**9, threads=threads, device="cpu")
warm = dataclasses.replace(cfg, steps=1000)
train_expert(warm, out, log=lambda *a: None, progress=False)
t0 = time.time()
train_expert(cfg, out, log=lambda *a: None, progress=False)
print(json.dumps({"env": env, "backend": backend, "steps_per_s": (steps - 1000) / (time.time() - t0)}))
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["hopper-param", "walker-param", "ant-dir"])
    p.add_argument("--backends", nargs="+", default=["sb3", "sbx"])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    rows = []
    for env in a.envs:
        for backend in a.backends:
            with tempfile.TemporaryDirectory() as out:
                res = subprocess.run([sys.executable, "-c", CHILD, env, backend, str(a.steps), str(a.threads), out], capture_output=True, text=True)
                if res.returncode:
                    raise SystemExit(f"{env} {backend} failed:\n{res.stderr[-3000:]}")
                rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
                print(f"{env:14s} {backend}: {rows[-1]['steps_per_s']:.0f} env steps/s (1 gradient step each)", flush=True)


if __name__ == "__main__":
    main()
