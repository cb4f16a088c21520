"""World-model factory: ``make_world_model(name, config, scenario=None)`` (DESIGN.md §8).

Names: "layout" (default, training-free; systems/imagination/world_models/layout.py, imported lazily),
"learned" (issue 16: a torch UNet-ensemble map completer trained on procedural homes of the
training seed range; systems/imagination/world_models/learned.py, weights in models/world_model/;
missing or corrupt weights: ValueError with one line), "oracle" / "noisy_oracle" (simulation only, the clearly labelled upper bound: they need the
scenario whose true scene they render), "none" (the paper's No Imagination row).

``config`` is the backend's config dataclass (``config_type(name)``), a dict / YAML text of it
(loaded with pydrake's yaml_load_typed, so a typo in a key is an error), or None for defaults.
"""

import dataclasses

import yaml
from pydrake.common.yaml import yaml_load_typed

from systems.imagination.world_models.base import NoImagination

WORLD_MODEL_NAMES = ("layout", "oracle", "noisy_oracle", "none", "remote", "learned")
ORACLE_NAMES = ("oracle", "noisy_oracle")


def config_type(name: str):
    """The config dataclass of a backend (None for "none"; the layout module's own for "layout")."""
    name = _canonical(name)
    if name == "remote":
        from systems.imagination.world_models.remote import RemoteConfig
        return RemoteConfig
    if name == "learned":
        from systems.imagination.world_models.learned import LearnedConfig
        return LearnedConfig
    if name == "oracle":
        from systems.imagination.world_models.oracle import OracleConfig
        return OracleConfig
    if name == "noisy_oracle":
        from systems.imagination.world_models.oracle import NoisyOracleConfig
        return NoisyOracleConfig
    if name == "layout":
        try:
            from systems.imagination.world_models import layout
        except ImportError as e:
            raise ValueError(f"world model 'layout' is not available: {e}") from e
        return getattr(layout, "LayoutConfig", None)
    return None


def _canonical(name: str) -> str:
    key = str(name).strip().lower().replace("-", "_")
    if key not in WORLD_MODEL_NAMES:
        raise ValueError(f"unknown world model {name!r}; known: {', '.join(WORLD_MODEL_NAMES)}")
    return key


def _load_config(name: str, config):
    if config is None or dataclasses.is_dataclass(config):
        return config
    schema = config_type(name)
    if schema is None:
        raise ValueError(f"world model {name!r} takes no config, got {type(config).__name__}")
    text = yaml.safe_dump(config) if isinstance(config, dict) else str(config)
    return yaml_load_typed(schema=schema, data=text)


def check_available(name: str, weights: str | None = None) -> None:
    """Raises ValueError (one line) when a backend cannot be built on this machine for a reason a
    command line should report before any work: the `learned` backend's weights missing or corrupt.
    Other backends: nothing to check here (their errors surface at construction)."""
    if _canonical(name) == "learned":
        from systems.imagination.world_models.wm_net.net import WeightsError, load_weights
        from systems.imagination.world_models.learned import LearnedConfig
        try:
            load_weights(LearnedConfig().weights if weights is None else weights)
        except WeightsError as e:
            raise ValueError(str(e)) from None


def make_world_model(name: str, config=None, scenario=None):
    """Builds a WorldModel by name.

    scenario: a scenes.scenario.Scenario (or file path, LabelledMesh, SceneRaycaster) — required by
    the oracles (simulation only), ignored by the others.  Raises ValueError for an unknown name,
    a missing scenario or a bad config.
    """
    key = _canonical(name)
    if key == "none":
        return NoImagination()
    config = _load_config(key, config)
    if key == "remote":  # a client of scripts/serve_world_model.py (FlashWorld's request format)
        from systems.imagination.world_models.remote import RemoteConfig, RemoteWorldModel
        return RemoteWorldModel(config if config is not None else RemoteConfig())
    if key == "learned":
        from systems.imagination.world_models.base import WorldModelError
        from systems.imagination.world_models.learned import LearnedWorldModel
        try:
            return LearnedWorldModel(config)
        except WorldModelError as e:
            raise ValueError(str(e)) from None
    if key == "layout":
        try:
            from systems.imagination.world_models.layout import LayoutWorldModel
        except ImportError as e:
            raise ValueError(f"world model 'layout' is not available: {e}") from e
        return LayoutWorldModel(config) if config is not None else LayoutWorldModel()
    if scenario is None:
        raise ValueError(f"world model {key!r} is a simulation-only oracle: it needs the scenario "
                         "(the true scene it renders)")
    from systems.imagination.world_models.oracle import (NoisyOracleConfig, NoisyOracleWorldModel, OracleConfig,
                                                         OracleWorldModel)
    if key == "oracle":
        if config is not None and not isinstance(config, OracleConfig):
            raise ValueError(f"oracle config must be an OracleConfig, got {type(config).__name__}")
        return OracleWorldModel(scenario, config)
    if config is not None and not isinstance(config, NoisyOracleConfig):
        raise ValueError(f"noisy_oracle config must be a NoisyOracleConfig, got {type(config).__name__}")
    return NoisyOracleWorldModel(scenario, config)
