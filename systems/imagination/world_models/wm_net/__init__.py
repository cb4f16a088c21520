"""The learned world model's parts (issue 16): the compact class set and input channels
(``classes``), the ensemble of small UNets (``net``), the training data cut from procedural
scenes of the training seed range (``data``; imports scenes, never used at inference), the
training loop (``train``) and the offline metrics and baselines (``metrics``).
The backend itself is ``systems/imagination/world_models/learned.py``."""
