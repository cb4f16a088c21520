"""Data files shipped with systems (language_prior.json: see scripts/build_language_prior.py)."""
