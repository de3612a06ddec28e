"""The simulated crowd's answer model and guards, against hand-derived values and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from service.core.gait.features import FEATURE_NAMES
from service.core.study.design import DEFAULT_ITEMS, default_attention_check
from service.simulation.answer_model import (
    CrowdModel,
    FeatureScale,
    attention_answers,
    latent_dominance,
    likert_answers,
    watched_ms,
)
from service.simulation.crowd import CrowdConfig, check_loopback_url, expected_from_instruction

ITEMS = ("submissive", "withdrawn", "dominant", "confident")
SCALE = FeatureScale(mean=(10.0, 170.0, 1.3, 1.4), sd=(5.0, 8.0, 0.2, 0.2), combined_sd=2.0)


def _features(erect: float, head: float, speed: float, stride: float) -> np.ndarray:
    vector = np.full(len(FEATURE_NAMES), 123.0)  # the other 25 features must not matter
    for name, value in (("angle_neck_vertical_back", erect), ("angle_neck_head_back", head),
                        ("speed_head", speed), ("stride_length", stride)):
        vector[FEATURE_NAMES.index(name)] = value
    return vector


@pytest.mark.parametrize(
    ("cues", "expected"),
    [
        ((10.0, 170.0, 1.3, 1.4), 0.0),  # the reference mean
        ((15.0, 178.0, 1.5, 1.2), 0.0),  # z = (+1, +1, +1, -1): S = -1 + 1 + 1 - 1 = 0
        ((5.0, 178.0, 1.5, 1.6), math.tanh(4 / 2)),  # erect, head up, fast, long: S = 4
        ((20.0, 154.0, 1.1, 1.2), math.tanh(-6 / 2)),  # S = -2 - 2 - 1 - 1 = -6
    ],
)
def test_latent_dominance_hand_derived(cues: tuple[float, ...], expected: float) -> None:
    assert latent_dominance(_features(*cues), SCALE) == pytest.approx(expected, abs=1e-12)


def test_feature_scale_fit_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(40, len(FEATURE_NAMES))) * 3 + 7
    scale = FeatureScale.from_features(rows)
    idx = [FEATURE_NAMES.index(n) for n in ("angle_neck_vertical_back", "angle_neck_head_back",
                                            "speed_head", "stride_length")]
    picked = rows[:, idx]
    np.testing.assert_allclose(scale.mean, picked.mean(axis=0))
    np.testing.assert_allclose(scale.sd, picked.std(axis=0, ddof=1))
    z = (picked - picked.mean(axis=0)) / picked.std(axis=0, ddof=1)
    combined = -z[:, 0] + z[:, 1] + z[:, 2] + z[:, 3]
    assert scale.combined_sd == pytest.approx(combined.std(ddof=1))
    # By construction d = tanh(S / sd_S), so S / sd_S has unit spread over the reference rows.
    u = np.arctanh([latent_dominance(r, scale) for r in rows])
    assert u.std(ddof=1) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("d", "bias", "expected"),
    [
        (0.5, 0.0, {"submissive": 2, "withdrawn": 2, "dominant": 4, "confident": 4}),
        (0.9, 0.0, {"submissive": 1, "withdrawn": 1, "dominant": 5, "confident": 5}),  # 4.8
        (1.0, 0.5, {"submissive": 1, "withdrawn": 1, "dominant": 5, "confident": 5}),  # 6 -> 5
        (-0.2, -0.1, {"submissive": 4, "withdrawn": 4, "dominant": 2, "confident": 2}),  # 2.4
        (0.0, 0.0, {"submissive": 3, "withdrawn": 3, "dominant": 3, "confident": 3}),
    ],
)
def test_noise_free_answers(d: float, bias: float, expected: dict[str, int]) -> None:
    model = CrowdModel(sd_bias=0.0, sd_noise=0.0)
    assert likert_answers(d, bias, ITEMS, np.random.default_rng(0), model) == expected


def test_answer_distribution_matches_the_normal_cdf() -> None:
    model = CrowdModel(sd_noise=0.6)
    rng = np.random.default_rng(11)
    n = 20_000
    draws = np.array([likert_answers(0.3, 0.0, ("dominant",), rng, model)["dominant"]
                      for _ in range(n)])
    mu, sd = 3.0 + 2.0 * 0.3, 0.6
    edges = np.array([-np.inf, 1.5, 2.5, 3.5, 4.5, np.inf])
    expected = np.diff(norm.cdf((edges - mu) / sd))
    observed = np.bincount(draws, minlength=6)[1:] / n
    np.testing.assert_allclose(observed, expected, atol=0.01)


def test_unknown_items_are_neutral() -> None:
    model = CrowdModel(sd_bias=0.0, sd_noise=0.0)
    assert likert_answers(0.9, 0.0, ("tall",), np.random.default_rng(0), model) == {"tall": 3}


def test_attention_checks_pass_at_the_configured_rate() -> None:
    expected = {name: 4 for name in ITEMS}
    always = CrowdModel(attention_p=1.0)
    never = CrowdModel(attention_p=0.0)
    rng = np.random.default_rng(5)
    assert attention_answers(expected, rng, always) == expected
    failed = attention_answers(expected, rng, never)
    assert all(failed[k] != 4 and 1 <= failed[k] <= 5 for k in ITEMS)
    passes = sum(attention_answers(expected, rng, CrowdModel()) == expected for _ in range(5000))
    assert passes / 5000 == pytest.approx(0.97, abs=0.01)


def test_watch_time_is_one_viewing_plus_reaction() -> None:
    rng = np.random.default_rng(0)
    times = [watched_ms(60, 30.0, rng) for _ in range(500)]
    assert min(times) >= 2600 and max(times) <= 5500
    with pytest.raises(ValueError, match="n_frames >= 1 and fps > 0"):
        watched_ms(0, 30.0, rng)


def test_attention_instruction_is_read_like_a_person() -> None:
    items = [item.to_json() for item in DEFAULT_ITEMS]
    check = default_attention_check()
    assert expected_from_instruction(check.instruction, items) == dict(check.expected)
    assert expected_from_instruction("Choose '2' for every item.", items) == {n: 2 for n in ITEMS}
    assert expected_from_instruction("Choose 'Strongly disagree'.", items) == {
        n: 1 for n in ITEMS
    }
    assert expected_from_instruction("Watch carefully.", items) is None
    assert expected_from_instruction("Choose 'banana'.", items) is None


@pytest.mark.parametrize(
    "url", ["http://127.0.0.1:8000", "http://localhost:1/", "http://[::1]:8000", "http://127.9.9.9"]
)
def test_loopback_urls_are_accepted(url: str) -> None:
    assert check_loopback_url(url) == url.rstrip("/")


@pytest.mark.parametrize(
    "url", ["http://example.org", "http://10.0.0.1:8000", "http://0.0.0.0:8000",
            "ftp://127.0.0.1", "127.0.0.1:8000", "http://192.168.1.2"]
)
def test_other_hosts_are_refused(url: str) -> None:
    with pytest.raises(ValueError, match=r"loopback|http"):
        check_loopback_url(url)


def test_config_and_model_validation_name_the_value() -> None:
    with pytest.raises(ValueError, match="--participants is 0"):
        CrowdConfig(urls=("http://127.0.0.1:1",), study="demo", participants=0)
    with pytest.raises(ValueError, match="--concurrency is 0"):
        CrowdConfig(urls=("http://127.0.0.1:1",), study="demo", participants=1, concurrency=0)
    with pytest.raises(ValueError, match="not a loopback"):
        CrowdConfig(urls=("http://example.org",), study="demo", participants=1)
    with pytest.raises(ValueError, match="attention_p must be in"):
        CrowdModel(attention_p=1.5)
    with pytest.raises(ValueError, match="sd_bias and sd_noise must be >= 0"):
        CrowdModel(sd_noise=-1)
