"""What the per-step code of the project's LeafSystems shares: the sample index of
a time, a finiteness test on Python floats, a plant context per system context (a
scratch cache entry, so that one built diagram can run in several contexts at
once) and named outputs as slices of one packed output."""
import math

from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import CacheEntry, LeafSystem, ValueProducer

from rcm_drake.core.tick_timing import controller_callback

__all__ = ["SAMPLE_TOLERANCE", "sample_index", "all_finite", "declare_scratch", "scratch",
           "declare_plant_context", "plant_context", "declare_part_ports"]

#: Of a sample: absorbs the round-off of t = k * period.
SAMPLE_TOLERANCE = 1e-6
_floor = math.floor
_isfinite = math.isfinite


def sample_index(t: float, period: float) -> int:
    """Index k of the sample in force at time t: ``floor(t / period + 1e-6)``.

    At the sample instants t = k period this is k (as ``round(t / period)``, robust to
    the round-off of t); between samples it is the last sample (zero-order hold),
    e.g. when a plant with a smaller time step evaluates a block between ticks.
    """
    return _floor(t / period + SAMPLE_TOLERANCE)


def all_finite(values) -> bool:
    """True when every item of ``values`` (Python floats) is finite (no NaN, no inf)."""
    return all(map(_isfinite, values))


def declare_scratch(system: LeafSystem, description: str, allocate) -> CacheEntry:
    """Declare on ``system`` a scratch cache entry holding ``allocate()`` (a Python
    object), one per context of ``system`` (so one built diagram can run in several
    contexts at once); :func:`scratch` gives it to the per-step code, which sets
    what it uses before each use. It has no prerequisites (``nothing_ticket``):
    Drake never computes or invalidates it; nothing may ``Eval`` it."""
    return system.DeclareCacheEntry(
        description,
        ValueProducer(allocate=lambda: AbstractValue.Make(allocate()), calc=lambda context, value: None),
        {system.nothing_ticket()},
    )


def scratch(entry: CacheEntry, context):
    """The object of ``context`` held by the scratch cache ``entry``."""
    return entry.get_mutable_cache_entry_value(context).GetMutableValueOrThrow()


def declare_plant_context(system: LeafSystem, plant: MultibodyPlant, description: str) -> CacheEntry:
    """:func:`declare_scratch` of a context of ``plant``; :func:`plant_context` gives
    it to the per-step code, which poses it before each use."""
    return declare_scratch(system, description, plant.CreateDefaultContext)


#: The plant context held by a :func:`declare_plant_context` entry.
plant_context = scratch


def layout_slice(parts: dict, name: str) -> slice:
    """Where the part ``name`` is in a packed vector of ``parts`` (name -> size, in order)."""
    k = 0
    for part, n in parts.items():
        if part == name:
            return slice(k, k + n)
        k += n
    raise KeyError(name)


def declare_part_ports(system: LeafSystem, packed, parts: dict) -> dict:
    """Declare on ``system`` one vector output port per entry of ``parts`` (name ->
    size, in the order of the ``packed`` output port's layout), each a slice of
    ``packed``. Returns name -> OutputPort. A block whose per-step computation is one
    packed output (one Python callback per step; the controller splits it with a
    C++ Demultiplexer) keeps its named ports this way; each is computed only when
    something evaluates it (a controller's block: timed by a running TickClock,
    rcm_drake.core.tick_timing)."""
    ports, k = {}, 0
    for name, n in parts.items():
        if n == 1:
            def calc(context, output, k=k):
                output.SetAtIndex(0, packed.Eval(context)[k])
        else:
            def calc(context, output, sl=slice(k, k + n)):
                output.SetFromVector(packed.Eval(context)[sl])
        ports[name] = system.DeclareVectorOutputPort(name, n, controller_callback(calc), prerequisites_of_calc={packed.cache_entry().ticket()})
        k += n
    if k != packed.size():
        raise ValueError(f"parts of {packed.get_name()!r} sum to {k}, the port has {packed.size()}")
    return ports
