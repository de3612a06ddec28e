"""Frame update time of Algorithm 1's runtime for 1 to 10,000 characters.

A bank of 20 synthetic walks (engineer B's walker, 300 frames at 30 fps) labelled at random;
each character gets a gait of a random level through ``choose_character_gaits`` and walks in a
straight line. A frame update is one navigation step (root positions advanced by each
character's velocity) plus ``poses_at`` for every character: the poses a renderer would draw.
The paper's Table 3 reports about 11.5 ms a frame for 1 to 100 characters, rendering included;
this measures the pose update only (no rendering), so it is a floor, not a like-for-like
comparison.

Run from the repository root: ``.venv/bin/python benchmarks/characters.py``. The last line
printed is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from service.core.characters import (
    LEVELS5,
    CandidateGait,
    GaitBank,
    choose_character_gaits,
    poses_at,
)
from service.core.gait.synth import random_walker_params, synthesize_walk

PAPER_MS = 11.5
COUNTS = (1, 10, 100, 1000, 10_000)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="frame updates timed per count")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    candidates = []
    for i in range(20):
        gait = synthesize_walk(random_walker_params(rng), n_frames=300, fps=30.0, seed=i)
        candidates.append(
            CandidateGait(id=f"g{i:02d}", level5=LEVELS5[i % 5], fps=gait.fps, frames=gait.frames)
        )
    bank = GaitBank.from_gaits([(c.frames, c.fps) for c in candidates])
    position_of = {c.id: i for i, c in enumerate(candidates)}
    dt = 1.0 / 60.0
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    figures: dict[str, object] = {
        "benchmark": "characters",
        "paper_ms": PAPER_MS,
        "load_average_start": round(os.getloadavg()[0], 2),
        "counts": {},
    }
    for n in COUNTS:
        start = time.perf_counter()
        levels = [LEVELS5[int(i)] for i in rng.integers(5, size=n)]
        chosen = choose_character_gaits(candidates, levels, seed=rng)
        choose_ms = (time.perf_counter() - start) * 1e3
        index = np.array([position_of[c.id] for c in chosen])
        roots = rng.uniform(-50, 50, size=(n, 3))
        roots[:, 1] = 0.95
        heading = rng.uniform(-np.pi, np.pi, size=n)
        velocity = 1.3 * np.stack([np.sin(heading), np.zeros(n), np.cos(heading)], axis=1)
        starts = rng.uniform(0, 10, size=n)
        times, cpu_times = [], []
        t = 10.0
        for _ in range(args.frames):
            begin, cpu = time.perf_counter(), time.process_time()
            roots += velocity * dt
            poses = poses_at(bank, index, t, roots, start_times=starts, headings=heading)
            times.append(time.perf_counter() - begin)
            cpu_times.append(time.process_time() - cpu)
            t += dt
        assert poses.shape == (n, 16, 3)
        ms = np.array(times) * 1e3
        row = {
            "mean_ms": round(float(ms.mean()), 4),
            "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "cpu_mean_ms": round(float(np.mean(cpu_times)) * 1e3, 4),
            "choose_ms_total": round(choose_ms, 2),
            "share_of_paper_frame": round(float(ms.mean()) / PAPER_MS, 4),
        }
        figures["counts"][str(n)] = row  # type: ignore[index]
        print(
            f"{n:6d} characters: frame update {row['mean_ms']:.3f} ms mean, "
            f"{row['p99_ms']:.3f} ms p99, CPU {row['cpu_mean_ms']:.3f} ms "
            f"(paper, rendering included: {PAPER_MS} ms); "
            f"choosing their gaits took {choose_ms:.1f} ms"
        )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
