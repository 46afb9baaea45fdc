"""Other MJCF models of the Lite3 adapted to the project's conventions: our own file is unchanged by it, a variant
written the way other sources write it (``_joint`` names, its own actuators, sensors, floor, base and feet names,
capsule feet) runs under the project's PD drive with its own joint properties kept, and the profile's drive
parameters (armature, damping, friction loss, strength, delay) reach the simulation."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from hal.sim.model import (
    LITE3_XML,
    ModelError,
    ModelNames,
    ModelSource,
    adaptation,
    build_model,
    model_facts,
)
from hal.sim.robot import SimRobot
from hal.types import JointCommand
from pie_deploy.config.profile import load_profile
from tests.support.models import make_variant_mjcf


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def _arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    return {k: getattr(model, k) for k in dir(model) if isinstance(getattr(model, k, None), np.ndarray)}


def test_adapting_our_own_file_changes_nothing(profile):
    ours = _arrays(build_model(profile))
    adapted = _arrays(build_model(profile, source=ModelSource(str(LITE3_XML))))
    assert ours.keys() == adapted.keys()
    different = [k for k in ours if ours[k].shape != adapted[k].shape or not np.array_equal(ours[k], adapted[k])]
    assert different == []


def test_a_variant_runs_under_the_project_drive_with_its_own_joint_properties(profile, tmp_path):
    source = ModelSource(str(make_variant_mjcf(tmp_path, armature=0.02, damping=0.05, frictionloss=0.1)))
    info = adaptation(profile, source)
    assert info.joints["FL_HipX"] == "FL_HipX_joint" and info.base == "trunk" and info.imu == "imu_site"
    assert info.feet == ["FL_toe", "FR_toe", "HL_toe", "HR_toe"] and info.camera == "profile"
    assert len(info.replaced_actuators) == 12 and info.removed_world_geoms == ["floor"]
    assert info.removed_sensors == 2  # the two actuatorpos sensors of the replaced actuators

    model = build_model(profile, source=source)
    assert model.nu == 12 and int(model.actuator_gaintype[0]) == int(mujoco.mjtGain.mjGAIN_FIXED)
    np.testing.assert_array_equal(model.actuator_forcerange[:, 1], profile.joints.torque_limit)
    facts = model_facts(profile, source)
    assert facts["armature"] == [0.02] * 12 and facts["damping"] == [0.05] * 12 and facts["frictionloss"] == [0.1] * 12
    assert facts["foot_shape"] == "capsule" and facts["foot_size_m"] == pytest.approx(0.024)
    assert facts["torque_limit"] == [30.0] * 12  # the model's own actuators' limit, listed; the profile's applied

    robot = SimRobot(profile, model=source)
    stand = profile.stand
    for _ in range(50):  # 1 s holding the stand pose under the project's PD drive
        robot.send(JointCommand.hold(stand.pose_array, stand.kp, stand.kd))
    truth = robot.ground_truth()
    assert np.max(np.abs(truth.q - stand.pose_array)) < 0.1
    assert 0.2 < truth.base_pos[2] < 0.4 and abs(truth.rpy[1]) < 0.1
    assert np.all(truth.foot_clearance < 0.005)  # capsule feet on the ground, measured from their radius
    assert np.linalg.norm(robot.read_state().imu.acc) == pytest.approx(9.81, abs=0.3)


def test_names_given_by_the_user_and_refusals(profile, tmp_path):
    path = make_variant_mjcf(tmp_path, foot_name="paw")
    paws = ("FL_paw", "FR_paw", "HL_paw", "HR_paw")
    named = ModelSource(str(path), ModelNames(base="trunk", imu="imu_site", feet=paws))
    assert adaptation(profile, named).feet == ["FL_paw", "FR_paw", "HL_paw", "HR_paw"]
    with pytest.raises(ModelError, match=r"no body named 'chassis' \(--base-body\)"):
        build_model(profile, source=ModelSource(str(path), ModelNames(base="chassis")))
    with pytest.raises(ModelError, match=r"no foot geom or body 'nope' .*give --foot FL=NAME"):
        build_model(profile, source=ModelSource(str(path), ModelNames(feet=("nope", "b", "c", "d"))))
    broken = tmp_path / "broken.xml"
    broken.write_text(path.read_text().replace('name="HR_Knee_joint"', 'name="HR_calf"'))
    with pytest.raises(ModelError, match=r"broken\.xml: no joint named 'HR_Knee' or 'HR_Knee_joint'"):
        build_model(profile, source=ModelSource(str(broken)))
    (tmp_path / "junk.xml").write_text("<mujoco><worldbody>")
    with pytest.raises(ModelError, match="not a loadable MJCF model"):
        build_model(profile, source=ModelSource(str(tmp_path / "junk.xml")))


def test_profile_drive_parameters_reach_the_simulation(profile):
    sim = dataclasses.replace(
        profile.sim, joint_armature=[0.03] * 12, joint_damping=[0.2] * 12, joint_frictionloss=[0.05] * 12,
        motor_strength=0.8, system_delay_s=0.006,
    )  # fmt: skip
    tuned = dataclasses.replace(profile, sim=sim)
    model = build_model(tuned)
    dof = model.jnt_dofadr[1:13]
    np.testing.assert_allclose(model.dof_armature[dof], 0.03)
    np.testing.assert_allclose(model.dof_damping[dof], 0.2)
    np.testing.assert_allclose(model.dof_frictionloss[dof], 0.05)
    robot = SimRobot(tuned)
    np.testing.assert_allclose(robot.model.actuator_forcerange[:, 1], 0.8 * np.asarray(profile.joints.torque_limit))
    assert robot._delay_steps == 6
    bad_values = (
        ({"joint_armature": [0.1] * 3}, "expected 12 values"),
        ({"motor_strength": float("nan")}, r"\(0, 10\]"),
    )
    for bad, match in bad_values:
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(profile.sim, **bad)
