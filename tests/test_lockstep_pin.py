"""Speed work must not change what the rig measures: the default drive's lockstep runs give
the models they gave before it, to 1e-9 (issue 16).

The pins were measured at commit 31d3645 (before the table CRC, the first of the speed
changes): ``configs/bench.toml``, 30 and 90 m/min (a linear and a rate-limited run), on
ramprig's DBC and as a CANopen device; per run a_0, a_1, a_2, the dead time and the fit's
RMSE. A change that moves them is a change of results, not of speed: say so and re-pin.

Re-pinned once: CANopen's default became CiA 301's synchronous TPDO, sampled at SYNC, and
the simulated drive's sensor then draws its noise one cycle earlier against the record (the
same samples in time, another noise realisation). The CANopen drive that answers after the
cycle keeps the pin of 31d3645.
"""

from __future__ import annotations

import dataclasses

import pytest

from ramprig_configs.device import DriveConfig
from rig.app.campaign import run_campaign
from rig.app.config import load_bench

PINS = {
    "dbc": [
        (
            1.0200906175293005,
            0.11239639566839525,
            0.006418393155803913,
            0.021179666361057656,
            0.0004989248977042085,
        ),
        (
            1.0209081333279924,
            0.19257420025023175,
            0.016210498921405542,
            0.0,
            0.014912100972045922,
        ),
    ],
    "canopen": [
        (
            1.0201666564632994,
            0.1125476531280475,
            0.006448456998934238,
            0.02102598844637575,
            0.00048363895896601076,
        ),
        (
            1.0209129335052562,
            0.19258021031676398,
            0.01621106642758329,
            0.0,
            0.014928590047853293,
        ),
    ],
    "canopen/after_cycle": [
        (
            1.0201641621976,
            0.11252624445363983,
            0.006445269477762758,
            0.02105187306358485,
            0.0004832151312078831,
        ),
        (
            1.0209162938487424,
            0.19257940098370563,
            0.016212061273091556,
            0.0,
            0.01492648138182976,
        ),
    ],
}


@pytest.mark.parametrize("drive", sorted(PINS))
def test_lockstep_models_are_what_they_were(drive: str, tmp_path) -> None:
    protocol, _, sampled = drive.partition("/")
    bench = load_bench()
    campaign = dataclasses.replace(bench.campaign, line_speeds_m_min=(30.0, 90.0),
                                   report=False, listen_s=0.0)  # fmt: skip
    history = dataclasses.replace(bench.history, enabled=False)
    config = DriveConfig(protocol=protocol, feedback_sampled=sampled or None)  # type: ignore[arg-type]
    bench = dataclasses.replace(bench, campaign=campaign, drive=config, history=history)
    result = run_campaign(bench, tmp_path, progress=None)
    for run, pin in zip(result.runs, PINS[drive], strict=True):
        got = [*run.ident.model.a, run.ident.delay_s, run.ident.fit.rmse]
        assert got == pytest.approx(pin, rel=1e-9, abs=1e-15), run.line_speed_m_min
