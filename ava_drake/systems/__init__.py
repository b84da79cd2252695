"""The blocks of the paper's Figure 3, each a Drake ``LeafSystem``."""

from .allocator import PseudoInverseAllocator
from .disturbance import DisturbanceSource
from .ground import GroundContact
from .joint_stops import JointStops
from .motors import MotorDynamics
from .plant import PayloadDynamics, SubAircraftAttitudeDynamics
from .px4 import Px4AttitudeController
from .recorder import FlightRecorder
from .reference import ReferenceSource
from .sensor import PayloadStateSensor
from .tlc import TlcController

__all__ = [
    "PayloadDynamics",
    "SubAircraftAttitudeDynamics",
    "Px4AttitudeController",
    "TlcController",
    "PseudoInverseAllocator",
    "ReferenceSource",
    "DisturbanceSource",
    "JointStops",
    "GroundContact",
    "MotorDynamics",
    "PayloadStateSensor",
    "FlightRecorder",
]
