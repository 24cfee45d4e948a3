"""Bus load: worst-case frame lengths and the load of the HIL's default rates."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_hil.bus_load import bus_load_report, configured_rates_hz, frame_bits, load
from robot_hil.config import RigConfig
from robot_hil.drive_options import default_drive_config
from robot_sim.scenario import scenario_preset


def test_an_8_byte_frame_is_111_to_135_bits() -> None:
    assert (frame_bits(8, worst_case_stuffing=False), frame_bits(8)) == (111, 135)
    assert frame_bits(0) == 47 + 8
    with pytest.raises(ValueError, match="n_bytes"):
        frame_bits(9)


@pytest.mark.parametrize(("pose_every", "percent_1M"), [(10, 28.6), (1, 40.8)])
def test_the_load_of_the_configured_rates(pose_every: int, percent_1M: float) -> None:
    sc = scenario_preset("paper-circle")
    cfg = RigConfig(sc, Path("RobotPlant.fmu"), default_drive_config(sc, pose_every_n_cycles=pose_every))
    rates = configured_rates_hz(cfg)
    assert rates["PoseMeasurement"] == 1000.0 / pose_every and rates["EncoderFeedback"] == 1000.0
    assert 100 * load(rates, 1e6) == pytest.approx(percent_1M, abs=0.05)
    assert load(rates, 5e5) == pytest.approx(2 * load(rates, 1e6))
    # The frames of one simulated second at those rates load the bus as the rates do.
    report = bus_load_report(cfg, {name: round(r) for name, r in rates.items()}, 1.0)
    assert report["1000000"]["frames_worst_case"] == pytest.approx(report["1000000"]["configured_worst_case"])
    assert report["1000000"]["frames_no_stuffing"] < report["1000000"]["frames_worst_case"]
