"""Simulation-only ground-truth monitors ("gt_" ports; never read by the navigator).

:class:`GroundTruthMonitor` counts what DESIGN.md section 6 records for an episode:

- collisions: contact onsets between the robot and anything but the floor. A geometry pair that
  comes into contact counts once; it counts again only after it has been out of contact for
  longer than ``release_s`` (so chattering of a body pressed against a wall is one collision).
- hazard entries: the base centre entering a pit footprint (axis-aligned rectangle of the
  scenario's pit hazards), and every clutter contact onset (touching clutter is a collision AND
  a hazard entry, SCENARIO_FORMAT.md).
- in_hazard / hazard_kind: the base centre is inside a pit now ("pit"), or the robot touches
  clutter now ("clutter"); "" otherwise.

The bookkeeping lives in abstract state (an immutable MonitorMemory) updated by a periodic
unrestricted update event at ``MonitorConfig.rate_hz``.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort, State

from scenes import categories
from scenes.drake_scene import SceneGeometryIds
from scenes.scenario import Scenario
from systems.types import GroundTruthEvents


@dataclasses.dataclass(kw_only=True)
class MonitorConfig:
    rate_hz: float = 20.0  # update rate (a touch shorter than 1/rate_hz may be missed)
    release_s: float = 0.25  # a pair must be apart this long before a new contact counts again


@dataclasses.dataclass(frozen=True, kw_only=True)
class ContactPair:
    """A robot-scene contact, keyed by the two geometry ids (as ints, sorted)."""

    key: tuple  # (smaller id, larger id)
    category_id: int  # the scene side's category (0 when neither side is scene geometry)
    name: str  # the scene side's primitive name


@dataclasses.dataclass(frozen=True, kw_only=True)
class MonitorMemory:
    """The monitor's whole state (immutable: Drake's deepcopy of abstract state is then free)."""

    collisions: int = 0  # contact onsets so far
    hazard_entries: int = 0  # pit entries + clutter contact onsets so far
    hazard_kind: str = ""  # "pit" | "clutter" | "" now
    contact_names: tuple = ()  # scene primitives in contact now
    last_contact: tuple = ()  # ((pair key, last time in contact (s)), ...)
    in_pit: bool = False  # base centre inside a pit at the last update

    def __deepcopy__(self, memo):
        return self

    def events(self) -> GroundTruthEvents:
        return GroundTruthEvents(collisions=self.collisions, hazard_entries=self.hazard_entries,
                                 in_hazard=bool(self.hazard_kind), hazard_kind=self.hazard_kind,
                                 contact_names=self.contact_names)


# ------------------------------------------------------------------------------------------
# Pure functions.

def pit_rects(scenario: Scenario) -> np.ndarray:
    """(N, 4) array of pit rectangles (x0, y0, x1, y1)."""
    rows = [(h.center[0] - h.size[0] / 2, h.center[1] - h.size[1] / 2,
             h.center[0] + h.size[0] / 2, h.center[1] + h.size[1] / 2)
            for h in scenario.hazards if h.kind == "pit"]
    return np.array(rows, float).reshape(-1, 4)


def in_pit(rects: np.ndarray, xy) -> bool:
    """True if the point lies strictly inside any pit rectangle."""
    if len(rects) == 0:
        return False
    x, y = float(xy[0]), float(xy[1])
    return bool(np.any((rects[:, 0] < x) & (x < rects[:, 2]) & (rects[:, 1] < y) & (y < rects[:, 3])))


def contact_pairs(contact_results: ContactResults, scene: SceneGeometryIds) -> list[ContactPair]:
    """The geometry pairs in contact (point-pair and hydroelastic), floor excluded."""
    ids = []
    for i in range(contact_results.num_point_pair_contacts()):
        pp = contact_results.point_pair_contact_info(i).point_pair()
        ids.append((pp.id_A, pp.id_B))
    for i in range(contact_results.num_hydroelastic_contacts()):
        surface = contact_results.hydroelastic_contact_info(i).contact_surface()
        ids.append((surface.id_M(), surface.id_N()))
    pairs = {}
    for a, b in ids:
        key = tuple(sorted((a.get_value(), b.get_value())))
        side = a if a in scene.labels else b
        cat, name = scene.labels.get(side, (categories.UNKNOWN, ""))
        if cat == categories.FLOOR:
            continue
        pairs[key] = ContactPair(key=key, category_id=int(cat), name=name)
    return list(pairs.values())


def update_events(memory: MonitorMemory, pairs: list[ContactPair], base_in_pit: bool, t: float,
                  release_s: float) -> MonitorMemory:
    """One monitor step: counts contact onsets and hazard entries; returns the new memory."""
    collisions = memory.collisions
    hazard_entries = memory.hazard_entries
    last = dict(memory.last_contact)
    touching_clutter = False
    for p in pairs:
        seen = last.get(p.key)
        if seen is None or t - seen > release_s:
            collisions += 1
            if p.category_id == categories.CLUTTER:
                hazard_entries += 1
        last[p.key] = t
        touching_clutter |= p.category_id == categories.CLUTTER
    if base_in_pit and not memory.in_pit:
        hazard_entries += 1
    kind = "pit" if base_in_pit else ("clutter" if touching_clutter else "")
    # Pairs apart for longer than release_s are forgotten (keeps the memory small).
    return MonitorMemory(
        collisions=collisions, hazard_entries=hazard_entries, hazard_kind=kind,
        contact_names=tuple(sorted({p.name for p in pairs})),
        last_contact=tuple(sorted((k, v) for k, v in last.items() if t - v <= release_s)),
        in_pit=bool(base_in_pit))


# ------------------------------------------------------------------------------------------
# System.

class GroundTruthMonitor(LeafSystem):
    """Counts collisions and hazard entries from contact results and the base pose.

    Input ports: contact_results (ContactResults), X_WB (RigidTransform)
    Output ports: gt_events (GroundTruthEvents)
    State: abstract [MonitorMemory], updated at ``config.rate_hz``.
    """

    def __init__(self, *, scenario: Scenario, scene: SceneGeometryIds,
                 config: MonitorConfig | None = None):
        super().__init__()
        self._config = MonitorConfig() if config is None else config
        if not self._config.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0 (got {self._config.rate_hz})")
        self._scene = scene
        self._pits = pit_rects(scenario)
        self._contacts = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._memory_index = self.DeclareAbstractState(AbstractValue.Make(MonitorMemory()))
        period = 1.0 / self._config.rate_hz
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "gt_events", lambda: AbstractValue.Make(GroundTruthEvents()), self._calc_events,
            {self.abstract_state_ticket(self._memory_index)})

    def _calc_events(self, context: Context, output):
        output.set_value(context.get_abstract_state(int(self._memory_index)).get_value().events())

    def _update(self, context: Context, state: State):
        memory = context.get_abstract_state(int(self._memory_index)).get_value()
        pairs = contact_pairs(self._contacts.Eval(context), self._scene)
        xy = self._X_WB.Eval(context).translation()[:2]
        memory = update_events(memory, pairs, in_pit(self._pits, xy), context.get_time(),
                               self._config.release_s)
        state.get_mutable_abstract_state(int(self._memory_index)).set_value(memory)


def AddGroundTruthMonitor(builder: DiagramBuilder, plant: MultibodyPlant, X_WB_port: OutputPort, *,
                          scenario: Scenario, scene: SceneGeometryIds,
                          config: MonitorConfig | None = None) -> GroundTruthMonitor:
    """Adds the monitor and connects the plant's contact results and the base pose."""
    monitor = builder.AddNamedSystem("gt_monitor", GroundTruthMonitor(
        scenario=scenario, scene=scene, config=config))
    builder.Connect(plant.get_contact_results_output_port(), monitor.GetInputPort("contact_results"))
    builder.Connect(X_WB_port, monitor.GetInputPort("X_WB"))
    return monitor
