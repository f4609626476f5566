"""Every structure the project simulates, described once: its label, a short name and a colour for narrow
columns, legends and ghosts, whether its channel carries wave variables, whether energy reservoirs pay its
compensation, and whether it is reconstructed from the paper's description (docs/model.md §5) rather than the
authors' code. Its laws are ``structures.<name>``; everything else reads what it is from here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Structure:
    """One structure's description (``CATALOG``)."""

    label: str
    """Its name in the UI and the tables."""
    short: str
    """Its name in a narrow column or a legend."""
    color: str
    """Its ghost's colour and its lines'."""
    wave: bool
    """Slot 1 of each direction is a wave variable: the network channel's wave energy limiter applies
    (``channel``), and the PD slave's port may reflect with gain > 1 (``impedance.divergence_hint``)."""
    reservoirs: bool = False
    """Energy reservoirs E'_m, E'_s pay its compensation: the stability rule allows what they hold
    (``stability.allowance``)."""
    reconstructed: bool = False
    """Rebuilt from the paper's description, not from the authors' code (docs/model.md §5)."""
    predicts: bool = False
    """Its master side predicts with a local model of the slave and the tissue (``pipeline.predict``)."""


CATALOG: dict[str, Structure] = {
    "direct": Structure("direct force feedback", "direct", "#8c564b", wave=False),
    "wvt": Structure("WVT (wave variables)", "WVT", "#9467bd", wave=True),
    "wvc": Structure("WVC (this paper)", "WVC", "#17becf", wave=True, reservoirs=True),
    "bate2011": Structure("[36] Bate 2011 (reconstructed)", "Bate'11", "#bcbd22", wave=False, reconstructed=True),
    "ye2009_force": Structure(
        "[37] Ye & Liu 2009, force (reconstructed)", "Ye'09 f", "#e377c2", wave=True, reconstructed=True
    ),
    "ye2010_trajectory": Structure(
        "[38] Ye & Liu 2010, trajectory (reconstructed)", "Ye'10 x", "#ff7f0e", wave=True, reconstructed=True
    ),
    "tdpa": Structure("TDPA (time-domain passivity)", "TDPA", "#2ca02c", wave=False),
    "wvc_predict": Structure(
        "WVC + wave prediction (beyond the paper)", "WVC+pred", "#1f77b4", wave=True, reservoirs=True, predicts=True
    ),
}
STRUCTURES = tuple(CATALOG)
LABELS = {name: s.label for name, s in CATALOG.items()}
RECONSTRUCTED = tuple(name for name, s in CATALOG.items() if s.reconstructed)
RESERVOIRS = tuple(name for name, s in CATALOG.items() if s.reservoirs)
WAVE = tuple(name for name, s in CATALOG.items() if s.wave)
PREDICTS = tuple(name for name, s in CATALOG.items() if s.predicts)
