"""Use cases of the model pipeline: training, activation, the served-model cache, gait payloads.

They sit between the web/CLI shell and the database layer and call the pure core.
"""
