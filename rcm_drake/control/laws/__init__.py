"""RCM laws behind one interface (:mod:`.interface`): ``controller:`` in a scenario
names an entry of :data:`REGISTRY` or a factory of one's own (``MODULE:FACTORY``,
:mod:`.registry`); ``law_settings:`` configures it.

The public names a law of one's own needs: :data:`LAW_INPUTS` (name -> (size,
meaning)), :data:`LAW_OUTPUT` (``v_rcm_cmd_W``), :func:`declare_law_inputs`,
:func:`declare_settings` and :func:`load_law_settings`.
"""

from rcm_drake.control.laws.interface import (  # noqa: F401 (the public interface)
    LAW_INPUTS,
    LAW_OUTPUT,
    LAW_SETTINGS,
    ZERO3,
    declare_law_inputs,
    declare_settings,
    load_law_settings,
    logged_outputs,
)
from rcm_drake.control.laws.registry import REGISTRY, resolve_law  # noqa: F401
