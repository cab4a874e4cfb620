"""A 6-axis F/T sensor read from the reaction force of Drake's weld joint."""
from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem

from rcm_drake.core.tick_timing import plant_callback
from rcm_drake.plant import names


class FtSensor(LeafSystem):
    """Ideal F/T reading from the weld ``ft_sensor_joint``.

    Input ``reaction_forces``: the plant's reaction-forces port (entry j is
    the force on joint j's child body, here the IDM, at the child frame Jc,
    expressed in Jc). Jc is the sensor frame S.

    Output ``ft_wrench_S`` (6, [torque; force]): the wrench the tool exerts ON
    the sensor about S's origin, expressed in S, as a real sensor reports it
    (at rest: the payload's weight, pointing down). It is the negative of the
    reaction on the IDM.
    """

    def __init__(self, plant: MultibodyPlant):
        LeafSystem.__init__(self)
        self._index = int(plant.GetJointByName(names.SENSOR_JOINT).index())
        self.reaction_forces_input = self.DeclareAbstractInputPort(
            "reaction_forces", AbstractValue.Make([SpatialForce()]))
        # Depends on the input only (not on time: no recomputation when only
        # the time changes).
        self.wrench_output = self.DeclareVectorOutputPort(
            "ft_wrench_S", 6, plant_callback(self._calc),
            prerequisites_of_calc={self.reaction_forces_input.ticket()})

    def _calc(self, context, output):
        F_on_idm = self.reaction_forces_input.Eval(context)[self._index]
        output.SetFromVector(-F_on_idm.get_coeffs())
