"""The simulated crowd: an answer model, an HTTP driver and a local server launcher."""

from service.simulation.answer_model import CrowdModel, FeatureScale, latent_dominance
from service.simulation.crowd import CrowdConfig, CrowdReport, check_loopback_url, run_crowd

__all__ = [
    "CrowdConfig",
    "CrowdModel",
    "CrowdReport",
    "FeatureScale",
    "check_loopback_url",
    "latent_dominance",
    "run_crowd",
]
