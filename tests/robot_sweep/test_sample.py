"""One sample on each backend: the plant FMU gives the in-process rows; the HIL rig comes close."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from robot_sweep.sample import STATUS_OK, draw_samples, run_sample
from robot_sweep.spec import SweepSpec

EXACT = ("posture_settling_s", "velocity_settling_s", "iae_posture", "peak_tau_Nm", "final_d_hat_m", "final_phi_hat_1")
# The HIL adds the frames' quantization (pose 1 mm, 0.0004 rad), which moves the instant a small error
# last crosses 0.01 but not the integral of the error, the torques or the estimates.
CLOSE = ("iae_posture", "peak_tau_Nm", "final_d_hat_m", "final_phi_hat_1")


def _spec(make_doc: Callable[..., dict[str, Any]], backend: str, fmu: Path, sensor_and_link: bool) -> SweepSpec:
    doc = make_doc(samples=3, backend=backend, fmu=str(fmu))
    doc["scenario"]["duration_s"] = 3.0
    if not sensor_and_link:  # the HIL's drive has its own noise and loss
        doc["parameters"] = {k: v for k, v in doc["parameters"].items() if not k.startswith(("sensor.", "link."))}
    return SweepSpec.from_dict(doc)


@pytest.mark.parametrize(("backend", "rel"), [("fmu", 1e-6), ("hil", 0.05)])
def test_a_backend_gives_the_rows_of_the_in_process_model(
    make_doc: Callable[..., dict[str, Any]], fmu_path: Path, backend: str, rel: float
) -> None:
    models = backend != "hil"
    spec = _spec(make_doc, backend, fmu_path, models)
    reference = _spec(make_doc, "inprocess", fmu_path, models)
    for sample in draw_samples(spec):
        row, expected = run_sample(spec, sample), run_sample(reference, sample)
        assert row["status"] == expected["status"] == STATUS_OK, row["reason"]
        for key in EXACT if backend == "fmu" else CLOSE:
            assert row[key] == pytest.approx(expected[key], rel=rel, abs=1e-9, nan_ok=True), key


def test_the_hil_backend_refuses_sensor_and_link_models(make_doc: Callable[..., dict[str, Any]]) -> None:
    from robot_sweep.spec import SpecError

    with pytest.raises(SpecError) as info:
        SweepSpec.from_dict(make_doc(backend="hil"))
    assert info.value.field.startswith(("parameters.sensor.", "parameters.link."))
