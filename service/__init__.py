"""Demeanor: crowdsourced perception studies of gait and the dominance model built on them."""

__version__ = "0.1.0"
