"""Shared by the calibrate tests: the verb group in-process, and the Lite3 driver's view of a state."""

from __future__ import annotations

import typer
from typer.testing import CliRunner, Result

from pie_deploy.commands import calibrate


def run_calibrate(args: list[str]) -> Result:
    """``pie-deploy calibrate *args`` on an app holding only this verb group (other verbs' imports stay out of
    these tests); user errors and failed checks come back as ``result.exception``."""
    app = typer.Typer()
    calibrate.register(app)

    @app.callback()
    def _root() -> None:  # keeps "calibrate" a sub-command even though it is the only one
        pass

    return CliRunner().invoke(app, ["calibrate", *args])


def through_the_driver(state, calibrated, position_offset=None):
    """What the Lite3 UDP driver delivers with the calibrated profile when the robot sends ``state`` as it reads
    (the faulty sim state put on the wire unconverted, then received with the calibrated IMU settings)."""
    from hal.lite3 import sdk
    from hal.lite3.udp import state_to_wire, wire_to_state
    from pie_deploy.commands.calibrate import raw_profile

    raw_imu = raw_profile(calibrated).imu
    packet, _ = sdk.pack_state(state_to_wire(state, raw_imu, tick_ms=0))
    return wire_to_state(sdk.unpack_state_record(packet), calibrated.imu, 0.0, position_offset)
