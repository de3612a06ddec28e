"""The paper's evaluation protocol, plain scikit-learn loop against ``repeated_cv``, one run.

179 synthetic gaits (engineer B's walker, varied by ``random_walker_params``) x the 29 features
of METHOD.md section 3. Labels: a latent dominance built from the walker's posture parameters
plus rater noise, ranked into five levels with sizes 12/30/95/30/12 (three levels: S = HS + S,
N, D = D + HD). The plain loop is
``cross_val_score(make_pipeline(MinMaxScaler((-1, 1)), SVC(kernel="rbf",
decision_function_shape="ovr")), X, y, cv=RepeatedStratifiedKFold(10, R, random_state=0))``.

The plain loop takes minutes for the full 2,000 repeats, so by default both are timed on the
same ``--compare-repeats`` (200) repeats, fold accuracies compared for equality, and the plain
loop's 2,000-repeat time is extrapolated linearly (said so in the output); ``repeated_cv`` is
also run and timed for the full ``--repeats`` (2,000), and its first ``--compare-repeats``
repeats are checked against the plain loop too (RepeatedStratifiedKFold draws repeat i the same
way whatever the total). ``--full`` times the plain loop on all 2,000 repeats instead.
Wall-clock ratios move with the machine's load (shared 2-core machines); the CPU-time ratios
of the single-threaded runs are the steadier comparison and are printed beside them.

Run from the repository root: ``.venv/bin/python benchmarks/cv_protocol.py``. The last line
printed is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.model_selection import RepeatedStratifiedKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC

from service.core.classifier import LEVELS5, repeated_cv, to_level3
from service.core.gait.features import compute_features
from service.core.gait.synth import random_walker_params, synthesize_walk

SIZES5 = (12, 30, 95, 30, 12)  # 179 gaits, the paper's count
# Walker parameters that move with dominance in random_walker_params, and their sign.
POSTURE = {
    "speed": 1.0,
    "arm_swing_deg": 1.0,
    "trunk_lean_deg": -1.0,
    "head_pitch_deg": -1.0,
    "arm_abduction_deg": 1.0,
}


def make_dataset(seed: int, noise: float) -> tuple[NDArray[np.float64], NDArray[np.str_]]:
    rng = np.random.default_rng(seed)
    gaits = [synthesize_walk(random_walker_params(rng), seed=i) for i in range(sum(SIZES5))]
    X = np.array([compute_features(g) for g in gaits])
    params = np.array([[g.metadata["walker"][k] for k in POSTURE] for g in gaits])
    z = (params - params.mean(axis=0)) / params.std(axis=0)
    latent = z @ np.array(list(POSTURE.values())) + rng.normal(0.0, noise, size=len(gaits))
    y = np.empty(len(gaits), dtype="<U2")
    y[np.argsort(latent)] = np.repeat(np.array(LEVELS5), SIZES5)
    return X, y


def plain_loop(X: NDArray[np.float64], y: NDArray[np.str_], repeats: int) -> NDArray[np.float64]:
    model = make_pipeline(
        MinMaxScaler(feature_range=(-1, 1)), SVC(kernel="rbf", decision_function_shape="ovr")
    )
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=repeats, random_state=0)
    scores: NDArray[np.float64] = cross_val_score(model, X, y, cv=cv)
    return scores


def timed(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, float, float]:
    """The result, wall seconds, and this process's CPU seconds (all threads)."""
    start, cpu = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start, time.process_time() - cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--compare-repeats", type=int, default=200)
    parser.add_argument("--full", action="store_true", help="time the plain loop on --repeats")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=2.0, help="rater noise on the latent")
    args = parser.parse_args()
    compare = args.repeats if args.full else min(args.compare_repeats, args.repeats)

    X, y5 = make_dataset(args.seed, args.noise)
    sizes = dict(zip(LEVELS5, SIZES5, strict=True))
    print(f"data: {X.shape[0]} gaits x {X.shape[1]} features, levels {sizes}")
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    figures: dict[str, Any] = {
        "benchmark": "cv_protocol",
        "n_gaits": int(X.shape[0]),
        "n_features": int(X.shape[1]),
        "n_splits": 10,
        "repeats": args.repeats,
        "compared_repeats": compare,
        "plain_extrapolated": not args.full,
        "cores": os.cpu_count(),
        "load_average_start": round(os.getloadavg()[0], 2),
    }
    for scheme, y in (("5", y5), ("3", to_level3(y5))):
        plain, t_plain, c_plain = timed(plain_loop, X, y, compare)
        ours1, t_ours1, c_ours1 = timed(repeated_cv, X, y, n_repeats=compare)
        ours2, t_ours2, _ = timed(repeated_cv, X, y, n_repeats=compare, n_jobs=2)
        gram, t_gram, c_gram = timed(repeated_cv, X, y, n_repeats=compare, engine="gram")
        full, t_full, _ = timed(repeated_cv, X, y, n_repeats=args.repeats, n_jobs=2)
        gram_full, t_gram_full, _ = timed(
            repeated_cv, X, y, n_repeats=args.repeats, n_jobs=2, engine="gram"
        )
        # Every out-of-fold prediction of every repeat, gram engine against the exact one.
        gram_full_equal = bool(np.array_equal(gram_full.oof_predictions, full.oof_predictions))
        equal = bool(np.array_equal(ours1.fold_accuracies.ravel(), plain))
        equal_threads = bool(np.array_equal(ours2.fold_accuracies.ravel(), plain))
        equal_gram = bool(np.array_equal(gram.fold_accuracies.ravel(), plain))
        equal_prefix = bool(np.array_equal(full.fold_accuracies[:compare].ravel(), plain))
        scale = args.repeats / compare
        plain_full = t_plain * scale
        row = {
            f"accuracy{scheme}": full.mean_accuracy,
            f"accuracy{scheme}_sd": full.sd_accuracy,
            f"plain_s_{compare}": round(t_plain, 3),
            f"exact_1thread_s_{compare}": round(t_ours1, 3),
            f"exact_2threads_s_{compare}": round(t_ours2, 3),
            f"gram_1thread_s_{compare}": round(t_gram, 3),
            "plain_s_full" + ("_extrapolated" if not args.full else ""): round(plain_full, 2),
            "exact_2threads_s_full": round(t_full, 2),
            "speedup_exact_1thread": round(t_plain / t_ours1, 2),
            "speedup_exact_2threads": round(t_plain / t_ours2, 2),
            "speedup_gram_1thread": round(t_plain / t_gram, 2),
            f"plain_cpu_s_{compare}": round(c_plain, 3),
            f"exact_1thread_cpu_s_{compare}": round(c_ours1, 3),
            f"gram_1thread_cpu_s_{compare}": round(c_gram, 3),
            "cpu_speedup_exact_1thread": round(c_plain / c_ours1, 2),
            "cpu_speedup_gram_1thread": round(c_plain / c_gram, 2),
            "identical_fold_accuracies": equal and equal_threads and equal_prefix,
            "identical_fold_accuracies_gram": equal_gram,
            "gram_2threads_s_full": round(t_gram_full, 2),
            "identical_predictions_gram_vs_exact_full": gram_full_equal,
        }
        figures[f"levels{scheme}"] = row
        print(f"\n{scheme} levels, 10 folds x {compare} repeats (same splits for all):")
        print(f"  plain cross_val_score loop     {t_plain:8.2f} s   (CPU {c_plain:.2f} s)")
        print(
            f"  repeated_cv exact, 1 thread    {t_ours1:8.2f} s   {t_plain / t_ours1:5.2f}x  "
            f"identical: {equal}  (CPU {c_ours1:.2f} s, {c_plain / c_ours1:.2f}x)"
        )
        print(
            f"  repeated_cv exact, 2 threads   {t_ours2:8.2f} s   {t_plain / t_ours2:5.2f}x  "
            f"identical: {equal_threads}"
        )
        print(
            f"  repeated_cv gram, 1 thread     {t_gram:8.2f} s   {t_plain / t_gram:5.2f}x  "
            f"identical: {equal_gram}  (CPU {c_gram:.2f} s, {c_plain / c_gram:.2f}x)"
        )
        label = "extrapolated" if not args.full else "measured"
        print(
            f"  {args.repeats} repeats: plain {plain_full:.1f} s ({label}); repeated_cv exact "
            f"with 2 threads {t_full:.1f} s measured; first {compare} repeats identical: "
            f"{equal_prefix}"
        )
        print(
            f"  gram engine, 2 threads, {args.repeats} repeats: {t_gram_full:.1f} s; every "
            f"prediction identical to the exact engine's: {gram_full_equal}"
        )
        print(f"  accuracy {100 * full.mean_accuracy:.2f} % (sd {100 * full.sd_accuracy:.2f})")
    figures["load_average_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
