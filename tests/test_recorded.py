import json

import cv2
import numpy as np
import pytest

from crackfill import geometry
from crackfill.errors import CrackfillError
from crackfill.recorded import load_frame, save_frame
from crackfill.sensors import RGBDFrame

K = np.array([[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def recorded(tmp_path):
    rng = np.random.default_rng(0)
    T = geometry.from_xyz_rpy([0.1, -0.5, 0.5], [np.pi, 0.0, 0.3])
    frame = RGBDFrame(rgb=rng.integers(0, 255, (240, 320, 3), dtype=np.uint8),
                      depth=rng.uniform(0.3, 0.6, (240, 320)).astype(np.float32), K=K,
                      T_base_flange=T)
    return frame, save_frame(frame, tmp_path, stem="f")


def test_a_saved_frame_loads_back(recorded):
    frame, paths = recorded
    again = load_frame(paths["rgb"], paths["depth"], paths["intrinsics"], paths["pose"])
    np.testing.assert_array_equal(again.rgb, frame.rgb)
    np.testing.assert_allclose(again.depth, frame.depth, atol=5e-4)  # 1 mm steps
    np.testing.assert_allclose(again.K, K)
    np.testing.assert_allclose(again.T_base_flange, frame.T_base_flange, atol=1e-6)
    text = paths["pose"].read_text().strip()
    np.testing.assert_allclose(load_frame(paths["rgb"], paths["depth"], paths["intrinsics"],
                                          text).T_base_flange, frame.T_base_flange, atol=1e-6)


def test_depth_as_npy_in_metres(recorded, tmp_path):
    frame, paths = recorded
    np.save(tmp_path / "d.npy", frame.depth)
    again = load_frame(paths["rgb"], tmp_path / "d.npy", paths["intrinsics"], paths["pose"])
    np.testing.assert_array_equal(again.depth, frame.depth)


def test_bad_inputs_name_the_file_and_the_problem(recorded, tmp_path):
    frame, paths = recorded
    (tmp_path / "junk.png").write_text("not an image")
    with pytest.raises(CrackfillError, match="junk.png: cannot read the colour image"):
        load_frame(tmp_path / "junk.png", paths["depth"], paths["intrinsics"], paths["pose"])
    cv2.imwrite(str(tmp_path / "d8.png"), np.zeros((240, 320), np.uint8))
    with pytest.raises(CrackfillError, match="d8.png: depth PNG must be single-channel 16-bit"):
        load_frame(paths["rgb"], tmp_path / "d8.png", paths["intrinsics"], paths["pose"])
    wrong = json.loads(paths["intrinsics"].read_text()) | {"width": 640, "height": 480}
    (tmp_path / "k.json").write_text(json.dumps(wrong))
    with pytest.raises(CrackfillError, match=r"is 320x240 but .*k.json says 640x480"):
        load_frame(paths["rgb"], paths["depth"], tmp_path / "k.json", paths["pose"])
    (tmp_path / "k2.json").write_text(json.dumps({"fx": 1}))
    with pytest.raises(CrackfillError, match="k2.json: missing width, height, fy, ppx, ppy"):
        load_frame(paths["rgb"], paths["depth"], tmp_path / "k2.json", paths["pose"])
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint16))
    with pytest.raises(CrackfillError, match="small.png is 10x10 but .* is 320x240"):
        load_frame(paths["rgb"], tmp_path / "small.png", paths["intrinsics"], paths["pose"])
    with pytest.raises(CrackfillError, match="not a UR pose"):
        load_frame(paths["rgb"], paths["depth"], paths["intrinsics"], "p[1, 2]")
