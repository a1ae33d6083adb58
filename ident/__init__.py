"""ramprig's identification core: the moment method of the seed paper, pure numerics.

``identify(Record(t, u, y), Settings())`` returns the all-pole model
W(s) = 1/(a_n s^n + ... + a_0), its fit, the ladder of orders and the preprocessing facts.
No files, no printing, no CAN.
"""

from ident import errors
from ident.errors import IdentError
from ident.fit import Fit, fit_metrics
from ident.identify import identify
from ident.inputs import InputFacts, InputKind, analyse_input
from ident.model import AllPoleModel
from ident.record import Ramp, Record
from ident.refine import crlb
from ident.results import Facts, IdentResult, Rung, Uncertainty
from ident.settings import Settings

__all__ = [
    "AllPoleModel",
    "Facts",
    "Fit",
    "IdentError",
    "IdentResult",
    "InputFacts",
    "InputKind",
    "Ramp",
    "Record",
    "Rung",
    "Settings",
    "Uncertainty",
    "analyse_input",
    "crlb",
    "errors",
    "fit_metrics",
    "identify",
]
