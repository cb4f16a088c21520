"""Imagination: occluder sampler, world-model backends, scale alignment / semantic transfer / fusion, async imagination."""
