"""Everything on the far side of the wire: the Rig interface, configuration, the
gravity-assistance and friction models, the controllers, the wire protocol and
the serial driver. Never imports `console` or `sim`."""
from rig.config import ConfigError, RigConfig
from rig.interface import Fault, LinkLost, Rig, RigError, RigInfo, Sample, Setpoints, Status

__all__ = ["ConfigError", "Fault", "LinkLost", "Rig", "RigConfig", "RigError", "RigInfo", "Sample", "Setpoints", "Status"]
