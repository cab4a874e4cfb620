"""Names of the set-up's model instances, bodies, frames and joints: the one place
the code spells them (docs/conventions.md, "Names of things in the plant").

The tool and trocar names are those of models/tool/ft_idm.sdf and
models/trocar/trocar.sdf; the instrument is built in code
(:func:`rcm_drake.plant.station.add_surgical_setup`) with the names below.
"""

#: Model instance of the F/T sensor and the IDM (models/tool/ft_idm.sdf).
TOOL = "ft_idm"
#: The sensor's mounting-side body, welded to the robot's flange.
SENSOR_BODY = "ft_sensor"
#: The weld between ``ft_sensor`` and ``idm`` whose reaction is the F/T reading.
SENSOR_JOINT = "ft_sensor_joint"
#: The sensor frame S (= the ``idm`` body frame), at the sensor's tool face.
SENSOR_FRAME = "ft_sensor_frame"
#: The instrument drive module, the body the sensor carries.
IDM_BODY = "idm"
#: Frame on the IDM's distal face where the shaft is welded.
INSTRUMENT_MOUNT = "instrument_mount"

#: Model instance of the instrument shaft (built in code).
INSTRUMENT = "instrument"
#: The shaft body; its body frame is at ``ee``, z distal.
SHAFT = "shaft"
#: Proximal end of the shaft on its axis: the paper's x_ee.
EE = "ee"
#: Wrist centre at the distal end: the paper's x_ins.
INS = "ins"

#: Model instance and moving body of the trocar (models/trocar/trocar.sdf).
TROCAR = "trocar"
#: The trocar's base body, welded to the world at the port frame P.
PORT_BASE = "port_base"
#: The trocar's prismatic joints along P's x, y, z.
TROCAR_JOINTS = ("trocar_x", "trocar_y", "trocar_z")

#: The robot's flange frame (z out of the flange face).
FLANGE = "flange"

#: Model instance of the tissue blocks (scenario key ``tissue``); each block's body is
#: its ``name`` or ``tissue_<i>`` (rcm_drake.plant.tissue).
TISSUE = "tissue"
TISSUE_PREFIX = "tissue_"
#: The tip's collision sphere on the shaft (only with tissue), distal pole at ``ins``.
TIP_GEOMETRY = "tip_collision"
