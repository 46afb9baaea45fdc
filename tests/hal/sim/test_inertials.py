"""Every link of the MuJoCo Lite3 carries the vendor URDF's mass, CoM and diagonal inertia, to the printed precision.

The table is written out here (from the corrected URDF table of 2026-12-15) rather than read from the reference
notes, which an installed copy of the project does not have. Each THIGH's CoM y points inward (toward the body's
centre line); each HIP has its own CoM, with Ixx and Izz swapped on the right hips. The shank's CoM y (about
-1.45e-6 m) and the foot's inertia (about 0) are allowed to be 0.
"""

from __future__ import annotations

from decimal import Decimal

import mujoco
import numpy as np
import pytest

from hal.sim.model import LITE3_XML

#: link -> (mass kg, CoM in the link frame m, (Ixx, Iyy, Izz) kg m^2 at the CoM), as printed in the URDF table.
URDF_TABLE: dict[str, tuple[str, tuple[str, str, str], tuple[str, str, str] | None]] = {
    "TORSO": ("5.6056", ("0", "0", "0"), ("0.02456", "0.05518", "0.07016")),
    "FL_HIP": ("0.55", ("-0.00601", "-0.0066532", "0.00034295"), ("3.949e-4", "4.028e-4", "4.472e-4")),
    "FR_HIP": ("0.55", ("-0.010579", "0.011358", "0.00048546"), ("4.472e-4", "4.028e-4", "3.949e-4")),
    "HL_HIP": ("0.55", ("0.010905", "-0.012636", "0.001051"), ("3.949e-4", "4.028e-4", "4.472e-4")),
    "HR_HIP": ("0.55", ("0.010354", "0.011423", "0.00049498"), ("4.472e-4", "4.028e-4", "3.949e-4")),
    **{
        f"{leg}_THIGH": ("0.86", ("-0.0039245", y, "-0.025146"), ("0.005736", "0.004960", "0.001436"))
        for leg, y in (("FL", "-0.014632"), ("HL", "-0.014632"), ("FR", "0.014632"), ("HR", "0.014632"))
    },
    **{
        f"{leg}_SHANK": ("0.153", ("0.0064794", "0", "-0.12157"), ("8.9039e-4", "9.0672e-4", "3.1266e-5"))
        for leg in ("FL", "FR", "HL", "HR")
    },
    # The foot's inertia is "~0" in the table: not compared.
    **{f"{leg}_FOOT": ("0.02", ("0", "0", "0"), None) for leg in ("FL", "FR", "HL", "HR")},
}


def _half_ulp(printed: str) -> float:
    """Half a unit in the last printed digit: the precision a printed value carries (``"0.004960"`` -> 5e-7)."""
    exponent = Decimal(printed).as_tuple().exponent
    assert isinstance(exponent, int)
    return 0.5 * 10.0**exponent


@pytest.fixture(scope="module")
def raw_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(LITE3_XML))


def _check(actual: float, printed: str, what: str) -> None:
    assert abs(actual - float(printed)) <= _half_ulp(printed) + 1e-15, f"{what}: model {actual!r}, URDF {printed}"


@pytest.mark.parametrize("link", sorted(URDF_TABLE))
def test_link_inertial_equals_the_urdf_table(raw_model, link):
    mass, com, inertia = URDF_TABLE[link]
    bid = mujoco.mj_name2id(raw_model, mujoco.mjtObj.mjOBJ_BODY, link)
    assert bid >= 0, f"lite3.xml has no body {link}"
    _check(float(raw_model.body_mass[bid]), mass, f"{link} mass")
    for i, value in enumerate(com):
        _check(float(raw_model.body_ipos[bid][i]), value, f"{link} CoM {'xyz'[i]}")
    # Diagonal inertia in the link frame: the principal frame must be the link frame itself.
    np.testing.assert_allclose(raw_model.body_iquat[bid], [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    if inertia is not None:
        for i, value in enumerate(inertia):
            _check(float(raw_model.body_inertia[bid][i]), value, f"{link} I{'xyz'[i] * 2}")


def test_every_body_is_in_the_table(raw_model):
    bodies = {raw_model.body(i).name for i in range(1, raw_model.nbody)}
    assert bodies == set(URDF_TABLE)


def test_thigh_com_points_inward_and_right_hips_swap_ixx_izz(raw_model):
    """The two facts an earlier table had wrong, stated as geometry rather than numbers."""

    def body(name: str) -> int:
        return mujoco.mj_name2id(raw_model, mujoco.mjtObj.mjOBJ_BODY, name)

    for leg in ("FL", "FR", "HL", "HR"):
        side = 1.0 if leg[1] == "L" else -1.0  # +y is left
        thigh_world_y = raw_model.body_pos[body(f"{leg}_HIP")][1] + raw_model.body_pos[body(f"{leg}_THIGH")][1]
        com_y = raw_model.body_ipos[body(f"{leg}_THIGH")][1]
        assert side * com_y < 0, f"{leg} thigh CoM points outward"
        assert abs(thigh_world_y + com_y) < abs(thigh_world_y)
        ixx, _, izz = raw_model.body_inertia[body(f"{leg}_HIP")]
        assert (ixx < izz) if side > 0 else (ixx > izz)
