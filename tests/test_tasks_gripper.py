"""The tactile Panda gripper and its touch_grid readout, in a bare MuJoCo scene.

The hand is fixed in space with gravity off and a free box between the
fingers, so each test is a few hundred physics steps of real MuJoCo (no LIBERO).
"""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("robosuite")

from tasks.tactile_gripper import (  # noqa: E402
    DEFAULT_GEOM_GRID,
    SENSOR_SIZE,
    add_tactile_pad,
    ensure_touch_grid_extension,
    register_tactile_gripper,
)
from tasks.tactile_sensor import PeakTracker, TouchGridReader, touch_grid_config  # noqa: E402

PAD_Z = 0.0934  # height of the pad centres in the hand's frame


def _scene_xml(obj_pos=(0.0, 0.0, PAD_Z), obj_half=(0.015, 0.015, 0.015), declare=True, grid=None) -> str:
    gripper = register_tactile_gripper(*([grid] if grid else []))(idn=0)
    root = gripper.root
    if declare:
        ensure_touch_grid_extension(root)
    option = root.find("option")
    if option is None:
        option = ET.SubElement(root, "option")
    option.set("gravity", "0 0 0")
    body = ET.SubElement(root.find("worldbody"), "body", name="object", pos=" ".join(map(str, obj_pos)))
    ET.SubElement(body, "freejoint")
    ET.SubElement(body, "geom", type="box", size=" ".join(map(str, obj_half)), mass="0.05")
    return ET.tostring(root, encoding="unicode")


class Squeeze:
    """A compiled scene plus helpers to open and close the real Panda actuators."""

    def __init__(self, xml: str):
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        sensors = ["gripper0_left_touch_grid", "gripper0_right_touch_grid"]
        self.reader = TouchGridReader(self.model, sensors, SENSOR_SIZE)
        for joint, q in (("gripper0_finger_joint1", 0.03), ("gripper0_finger_joint2", -0.03)):
            self.data.qpos[self.model.joint(joint).qposadr[0]] = q
        self.actuate(open_=True, steps=50)

    def actuate(self, open_: bool, steps: int) -> np.ndarray:
        self.data.ctrl[:] = [0.03, -0.03] if open_ else [0.0, 0.0]
        for _ in range(steps):
            mujoco.mj_step(self.model, self.data)
        return self.reader.read_pair(self.data)

    def push(self, force, steps: int = 100) -> np.ndarray:
        self.data.xfrc_applied[self.model.body("object").id, :3] = force
        for _ in range(steps):
            mujoco.mj_step(self.model, self.data)
        self.data.xfrc_applied[:] = 0
        return self.reader.read_pair(self.data)


@pytest.fixture(scope="module")
def centred():
    return Squeeze(_scene_xml())


def _row_centroid(normal: np.ndarray) -> float:
    rows = np.arange(normal.shape[0])[:, None]
    return float((rows * normal).sum() / normal.sum())


def test_compiled_model_has_both_touch_grid_sensors(centred):
    for finger in ("left", "right"):
        config = touch_grid_config(centred.model, f"gripper0_{finger}_touch_grid")
        assert config["nchannel"] == "3" and config["size"] == "32 32"


def test_without_the_plugin_declaration_the_model_does_not_compile():
    with pytest.raises(ValueError, match="touch_grid"):
        mujoco.MjModel.from_xml_string(_scene_xml(declare=False))


def test_gripper_keeps_panda_joints_actuators_and_visuals():
    from robosuite.models.grippers import GRIPPER_MAPPING, PandaGripper

    tactile, plain = GRIPPER_MAPPING["TactilePandaGripper"](idn=0), PandaGripper(idn=0)
    assert tactile.joints == plain.joints and tactile.actuators == plain.actuators
    assert tactile.visual_geoms == plain.visual_geoms
    np.testing.assert_array_equal(tactile.init_qpos, plain.init_qpos)
    assert tactile.dof == plain.dof == 1
    taxels = [g for g in tactile.contact_geoms if "_taxel_" in g]
    assert len(taxels) == 2 * DEFAULT_GEOM_GRID[0] * DEFAULT_GEOM_GRID[1]
    assert set(tactile.important_geoms["left_fingerpad"]) > {t for t in taxels if "left" in t}


def test_free_space_reads_zero_and_a_squeeze_reads_on_both_fingers(centred):
    assert centred.reader.read_pair(centred.data).shape == (32, 64, 3)
    assert not np.any(centred.actuate(open_=True, steps=10))
    closed = centred.actuate(open_=False, steps=1500)
    left, right = closed[:, :32, 0], closed[:, 32:, 0]
    assert left.sum() > 1.0 and right.sum() > 1.0
    assert np.all(closed[..., 0] >= 0.0), "normal force is non-negative by convention"
    # the 30 mm box covers the whole 16 mm pad: many taxels, not one contact point
    assert (left > 0).sum() > 16 and (right > 0).sum() > 16
    reopened = centred.actuate(open_=True, steps=300)
    assert not np.any(reopened)


def test_shear_is_the_object_force_on_the_pad_along_site_axes(centred):
    centred.actuate(open_=False, steps=1500)
    toward_tips = centred.push((0.0, 0.0, 0.5))  # hand +z is each site's +y
    assert toward_tips[:, :32, 2].sum() > 0.1 and toward_tips[:, 32:, 2].sum() > 0.1
    along_x = centred.push((0.5, 0.0, 0.0))  # hand +x is the right site's +x, the left's -x
    assert along_x[:, 32:, 1].sum() > 0.1 and along_x[:, :32, 1].sum() < -0.1
    centred.actuate(open_=True, steps=300)


def test_contact_location_moves_the_map():
    small = (0.015, 0.015, 0.003)  # a 6 mm tall bar across the pad
    low = Squeeze(_scene_xml(obj_pos=(0.0, 0.0, PAD_Z - 0.005), obj_half=small)).actuate(open_=False, steps=1500)
    high = Squeeze(_scene_xml(obj_pos=(0.0, 0.0, PAD_Z + 0.005), obj_half=small)).actuate(open_=False, steps=1500)
    for cols in (slice(0, 32), slice(32, 64)):
        assert low[:, cols, 0].sum() > 0.5 and high[:, cols, 0].sum() > 0.5
        # rows run from the palm to the fingertip
        assert _row_centroid(high[:, cols, 0]) > _row_centroid(low[:, cols, 0]) + 8


def test_finer_taxel_grid_resolves_more_contact_points():
    coarse = Squeeze(_scene_xml(grid=(4, 4))).actuate(open_=False, steps=1500)
    fine = Squeeze(_scene_xml(grid=(16, 16))).actuate(open_=False, steps=1500)
    assert (coarse[:, :32, 0] > 0).sum() <= 16 < (fine[:, :32, 0] > 0).sum()
    assert register_tactile_gripper((16, 16)).__name__ == "TactilePandaGripper_16x16"


def test_reader_layout_is_rows_cols_channels():
    model = mujoco.MjModel.from_xml_string(_scene_xml())
    data = mujoco.MjData(model)
    reader = TouchGridReader(model, ["gripper0_left_touch_grid"], SENSOR_SIZE)
    start = reader.normal_slices()[0].start
    data.sensordata[start + 2 * 32 * 32 + 5 * 32 + 7] = 3.0  # channel 2, row 5, col 7
    (tactile,) = reader.read(data)
    assert tactile.dtype == np.float32 and tactile[5, 7, 2] == 3.0 and np.count_nonzero(tactile) == 1


def test_reader_rejects_a_missing_sensor():
    model = mujoco.MjModel.from_xml_string(_scene_xml())
    with pytest.raises(ValueError, match="no touch_grid sensor 'nope'"):
        TouchGridReader(model, ["nope"], SENSOR_SIZE)


def test_peak_tracker_keeps_largest_magnitude_with_sign():
    peak = PeakTracker((1, 2, 1))
    peak.update(np.array([[[1.0], [-0.5]]], np.float32))
    peak.update(np.array([[[0.5], [-2.0]]], np.float32))
    peak.update(np.array([[[0.0], [1.0]]], np.float32))
    np.testing.assert_array_equal(peak.peak, [[[1.0], [-2.0]]])
    peak.clear()
    assert not peak.peak.any()


def test_add_tactile_pad_rejects_non_axis_normals():
    body = ET.Element("body")
    with pytest.raises(ValueError, match="orthogonal signed body axes"):
        add_tactile_pad(body, "pad", np.zeros(3), np.ones(3), normal=[0, 1, 1], up=[0, 0, 1])
