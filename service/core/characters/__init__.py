"""The paper's Algorithm 1: choosing labelled gaits of a level and animating characters."""
