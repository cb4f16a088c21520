"""The `learned` world model's shipped weights (learned.pt) and model card (MODEL_CARD.json); see
systems/imagination/world_models/learned.py and BUILD_NOTES.md "Learned world model (issue 16)"."""
