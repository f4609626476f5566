"""The teleoperation structures. Each module defines the two side laws, plain Python on floats that
``wvc_sim.kernel`` also compiles (so a law calls only ``math`` functions, ``max``/``min``/``abs`` and
conditional expressions), with ``c`` the lane's coefficients (``pipeline.Coefficients`` or a record of
``pipeline.COEFF_DTYPE``):

    master(c, X, r1, r2, h, E, E_in, E_out) -> MasterOut(f_md, xmp_dot, t1, t2, h, E, E_in, E_out, gain)
    slave(c, F, H, r1, r2, h, E, E_in, E_out) -> SlaveOut(f_s, xsd_dot, t1, t2, h, E, E_in, E_out, gain)

(``structures.outputs``: named records).

Both ports are implicit (backward Euler, see ``pipeline``). The master's velocity x'_m_dot = X - G f_md solves
together with the law, X being the scaled velocity the master would reach without f_md and G = c.G. The
tissue's force at the step's end f_s = max(F + H xsd_dot, c.f_floor) solves together with the slave law, F
being the force at xsd_dot = 0 and H >= 0 the tissue's stiffness through the slave (c.f_floor: 0 for
unilateral contact, -inf bonded). Each law solves its linear loop in closed form, as WVC's own same-instant
loops (docs/model.md §3.2); the floor is exact for a law whose xsd_dot falls as f_s rises (``docs/passivity.md``).

(r1, r2): the packet received this tick (sent one delay ago); (t1, t2): the packet sent; h: a side-local
history value one round trip old, returned updated; E, E_in, E_out: the side's energy states. FORWARD/BACKWARD
name what the channel carries.
What a structure is (its label, whether its channel carries waves, its reservoirs, whether it is reconstructed) is
``wvc_sim.catalog``.
"""

from __future__ import annotations

from types import ModuleType

from ..catalog import LABELS, STRUCTURES  # noqa: F401 (LABELS re-exported: what the UI imports)
from . import bate2011, direct, tdpa, wvc, wvt, ye2009_force, ye2010_trajectory

REGISTRY: dict[str, ModuleType] = {
    "direct": direct,
    "wvt": wvt,
    "wvc": wvc,
    "bate2011": bate2011,
    "ye2009_force": ye2009_force,
    "ye2010_trajectory": ye2010_trajectory,
    "tdpa": tdpa,
    "wvc_predict": wvc,  # WVC's laws; the prediction is the step's (``pipeline.predict``)
}
assert tuple(REGISTRY) == STRUCTURES
