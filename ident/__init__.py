"""ramprig's identification core: the moment method of the seed paper, pure numerics.

``identify(Record(t, u, y), Settings())`` returns the all-pole model
W(s) = 1/(a_n s^n + ... + a_0), its fit, the ladder of orders and the preprocessing facts.
No files, no printing, no CAN.
"""

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "AllPoleModel": "ident.model",
    "Facts": "ident.results",
    "Fit": "ident.fit",
    "IdentError": "ident.errors",
    "IdentResult": "ident.results",
    "InputFacts": "ident.inputs",
    "InputKind": "ident.inputs",
    "Ramp": "ident.record",
    "Record": "ident.record",
    "Rung": "ident.results",
    "Settings": "ident.settings",
    "Uncertainty": "ident.results",
    "analyse_input": "ident.inputs",
    "crlb": "ident.refine",
    "fit_metrics": "ident.fit",
    "identify": "ident.identify",
}
"""Where each name lives: imported on first use, so ``Settings`` (the CLI's defaults) comes
without scipy and python-control (PEP 562)."""


def __getattr__(name: str) -> Any:
    if name == "errors":
        return importlib.import_module("ident.errors")
    if name not in _WHERE:
        raise AttributeError(f"module 'ident' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


if TYPE_CHECKING:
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
