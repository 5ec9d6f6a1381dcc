"""A rig without hardware: plant physics (`sim.plant`), sensor models
(`sim.sensors`), a simulated participant (`sim.participant`) and `SimRig`, which
implements `rig.Rig` on top of them."""
from sim.sim_rig import SimRig

__all__ = ["SimRig"]
