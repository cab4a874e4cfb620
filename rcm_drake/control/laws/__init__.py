"""RCM laws behind one interface (:mod:`.interface`): ``controller:`` in a scenario
names an entry of :data:`REGISTRY`. Adding a law = one new module here plus one
line below; nothing else changes.

An entry maps a name to a factory ``(scenario, station) -> System`` whose system
has the named inputs :data:`~.interface.LAW_INPUTS` and the output ``v_rcm_cmd_W``.
"""

from rcm_drake.control.laws.admittance import make_adaptive_law
from rcm_drake.control.laws.fixed_rcm import make_fixed_rcm_law
from rcm_drake.control.laws.hybrid.law import make_hybrid_law
from rcm_drake.control.laws.interface import LAW_INPUTS, LAW_OUTPUT  # noqa: F401
from rcm_drake.control.laws.oracle import make_oracle_law

REGISTRY = {
    "adaptive": make_adaptive_law,  # the paper's projected admittance law
    "fixed_rcm": make_fixed_rcm_law,  # the classic fixed-RCM baseline
    "hybrid": make_hybrid_law,  # observer + feed-forward/correction + admittance (issue 10)
    "oracle": make_oracle_law,  # the trocar measured by a tracker (Sadeghian et al. 2019)
}
