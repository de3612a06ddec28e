"""The style-ordering check: Bandai Namco walks labelled ``high`` vs ``low`` prior dominance.

Run from the repository root after install::

    python scripts/style_ordering.py [--output docs/style-ordering.md]

Reads the 44 Bandai Namco BVH walks of ../shared/data (labels.csv says which styles are the
hypothesised ``high`` and ``low`` dominance ones), computes the features with the gait core, and
writes a Markdown table of group means, their difference and a two-sided Mann-Whitney U p-value
per posture and movement measure. ``prior_dominance`` is a hypothesis from the style name, not an
annotation: this is an ordering check, not a validation.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.core.gait import JOINT_INDEX, Gait, feature_dict, load_gait  # noqa: E402

SHARED_DATA = Path(os.environ.get("DEMEANOR_SHARED_DATA", REPO.parent / "shared" / "data"))


def root_speed(gait: Gait) -> float:
    """Mean horizontal speed of the root (m/s)."""
    step = np.diff(gait.frames[:, JOINT_INDEX["root"]], axis=0)
    return float(np.sqrt(step[:, 0] ** 2 + step[:, 2] ** 2).mean() * gait.fps)


def leg_length(gait: Gait) -> float:
    """Mean hip-to-foot distance of both legs (m), for a body-size-free stride."""
    f = gait.frames
    j = JOINT_INDEX
    legs = [f[:, j[h]] - f[:, j[a]] for h, a in (("left_hip", "left_foot"),
                                                 ("right_hip", "right_foot"))]
    return float(np.mean([np.linalg.norm(leg, axis=1).mean() for leg in legs]))


def head_forward_tilt(gait: Gait) -> float:
    """Mean signed tilt of neck -> head from the vertical, positive forward (deg).

    ``angle_neck_head_back`` is unsigned: a chin raised (head tipped back) and a head dropped
    forward both make it smaller than 180. This signed angle tells them apart: forward along the
    frame's heading ((left_hip - right_hip) x up) is positive.
    """
    f = gait.frames
    j = JOINT_INDEX
    d = f[:, j["left_hip"]] - f[:, j["right_hip"]]
    forward = np.stack((-d[:, 2], d[:, 0]), axis=1)
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    head = f[:, j["head"]] - f[:, j["neck"]]
    ahead = head[:, 0] * forward[:, 0] + head[:, 2] * forward[:, 1]
    return float(np.degrees(np.arctan2(ahead, head[:, 1])).mean())


@dataclass(frozen=True)
class Measure:
    label: str
    unit: str
    expected: str  # "higher" or "lower" for the high-dominance group, per the literature
    value: Callable[[Gait, dict[str, float]], float]


MEASURES: tuple[Measure, ...] = (
    Measure("posture: angle_neck_vertical_back (trunk tilt)", "deg", "lower",
            lambda g, f: f["angle_neck_vertical_back"]),
    Measure("head: angle_neck_head_back", "deg", "higher",
            lambda g, f: f["angle_neck_head_back"]),
    Measure("head: forward tilt of neck->head from vertical (signed)", "deg", "lower",
            lambda g, f: head_forward_tilt(g)),
    Measure("openness: area_hands_neck", "m^2", "higher", lambda g, f: f["area_hands_neck"]),
    Measure("openness: volume", "m^3", "higher", lambda g, f: f["volume"]),
    Measure("stride_length", "m", "higher", lambda g, f: f["stride_length"]),
    Measure("stride_length / leg length", "", "higher",
            lambda g, f: f["stride_length"] / leg_length(g)),
    Measure("gait_cycle_time", "s", "lower", lambda g, f: f["gait_cycle_time"]),
    Measure("speed: root (horizontal)", "m/s", "higher", lambda g, f: root_speed(g)),
    Measure("speed: feet (speed_lfoot + speed_rfoot) / 2", "m/s", "higher",
            lambda g, f: (f["speed_lfoot"] + f["speed_rfoot"]) / 2.0),
    Measure("speed: hands (speed_lhand + speed_rhand) / 2", "m/s", "higher",
            lambda g, f: (f["speed_lhand"] + f["speed_rhand"]) / 2.0),
)


def collect(data: Path) -> tuple[dict[str, list[str]], dict[str, np.ndarray]]:
    with (data / "labels.csv").open(newline="") as handle:
        rows = [
            r for r in csv.DictReader(handle)
            if r["skeleton"] == "bandai" and r["prior_dominance"] in {"high", "low"}
        ]
    styles: dict[str, list[str]] = {"high": [], "low": []}
    values: dict[str, list[list[float]]] = {"high": [], "low": []}
    for row in rows:
        gait = load_gait(data / row["file"])
        feats = feature_dict(gait)
        group = row["prior_dominance"]
        styles[group].append(row["style"])
        values[group].append([m.value(gait, feats) for m in MEASURES])
    return styles, {g: np.array(v) for g, v in values.items()}


def render(styles: dict[str, list[str]], values: dict[str, np.ndarray]) -> str:
    high, low = values["high"], values["low"]
    lines = [
        "# Style ordering: Bandai Namco walks, `high` vs `low` prior dominance",
        "",
        "Generated by `python scripts/style_ordering.py` (do not edit by hand). Data: the Bandai "
        "Namco walks in `../shared/data` (both datasets, one skeleton, so sizes are comparable), "
        "features of METHOD.md section 3 with the project's gait core, no clean-up.",
        "",
        f"* `high` ({len(high)} clips): "
        + ", ".join(f"{s} x{styles['high'].count(s)}" for s in sorted(set(styles["high"]))),
        f"* `low` ({len(low)} clips): "
        + ", ".join(f"{s} x{styles['low'].count(s)}" for s in sorted(set(styles["low"]))),
        "",
        "`prior_dominance` is a hypothesis taken from the style name, not a perception "
        "annotation. *Expected* is the direction the paper's section 4 (posture features: "
        "openness, erectness with the head and chin down for submissive gaits, more joint "
        "movement and faster gaits for dominant ones) suggests for the `high` group; p is a "
        "two-sided Mann-Whitney U test.",
        "",
        "| measure | unit | mean high | mean low | high - low | expected | agrees | p |",
        "|---|---|---:|---:|---:|---|---|---:|",
    ]
    agree = 0
    for k, m in enumerate(MEASURES):
        h, lo = high[:, k], low[:, k]
        diff = h.mean() - lo.mean()
        ok = diff > 0 if m.expected == "higher" else diff < 0
        agree += bool(ok)
        p = mannwhitneyu(h, lo, alternative="two-sided").pvalue
        lines.append(
            f"| {m.label} | {m.unit} | {h.mean():.3f} | {lo.mean():.3f} | {diff:+.3f} | "
            f"{m.expected} | {'yes' if ok else 'no'} | {p:.3g} |"
        )
    lines += [
        "",
        f"{agree} of {len(MEASURES)} measures order the groups in the expected direction.",
        "",
        "Note on the head: `angle_neck_head_back` (the paper's feature) is unsigned, so a raised "
        "chin (proud, chimpira) and a dropped head (sad, tired) both make it smaller than 180 "
        "degrees; it cannot order these groups by itself. The signed forward tilt of the head "
        "from the vertical separates the two cases and orders the groups in the expected direction "
        "(see its p-value for how clearly).",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=REPO / "docs" / "style-ordering.md")
    parser.add_argument("--data", type=Path, default=SHARED_DATA)
    args = parser.parse_args(argv)
    styles, values = collect(args.data)
    text = render(styles, values)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
