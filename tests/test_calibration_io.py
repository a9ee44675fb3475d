"""Camera calibration import (spherevs.imaging.calibration_io): each loader on files written here."""
import cv2
import numpy as np
import pytest

from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera, camera_from_config
from spherevs.imaging.calibration_io import CalibrationError, camera_from_opencv, load_camera

RNG = np.random.default_rng(7)
PTS = np.column_stack([RNG.uniform(-0.5, 0.5, 50), RNG.uniform(-0.4, 0.4, 50), RNG.uniform(0.8, 2.0, 50)])


def write_fs(path, **nodes):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in nodes.items():
        fs.write(k, v)
    fs.release()


K = np.array([[420.0, 0, 322.5], [0, 418.0, 241.5], [0, 0, 1]])


def test_toml_camera_table_and_bare_table(tmp_path):
    p = tmp_path / "cam.toml"
    p.write_text('[camera]\nmodel = "unified"\npx = 300.0\npy = 300.0\nu0 = 320.0\nv0 = 240.0\n'
                 'xi = 1.0\nphi = 2.0\ndead_zone_radius = 25.0\n')
    cam = load_camera(p)
    assert cam == camera_from_config({"model": "unified", "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
                                      "xi": 1.0, "phi": 2.0, "dead_zone_radius": 25.0})
    q = tmp_path / "bare.toml"
    q.write_text('model = "fisheye"\npx = 250.0\npy = 250.0\nu0 = 320.0\nv0 = 240.0\nk1 = -0.02\n')
    assert isinstance(load_camera(q), FisheyeCamera)
    assert load_camera(q, width=800, height=600).width == 800       # no size in the file: the caller's
    r = tmp_path / "sized.toml"
    r.write_text('[camera]\npx = 800.0\npy = 800.0\nu0 = 320.0\nv0 = 240.0\nwidth = 640\nheight = 480\n')
    with pytest.raises(CalibrationError, match="width"):
        load_camera(r, width=800)                                    # the file says 640
    bad = tmp_path / "bad.toml"
    bad.write_text('[camera]\nmodel = "perspective"\npx = -1.0\npy = 1.0\nu0 = 1.0\nv0 = 1.0\n')
    with pytest.raises(CalibrationError, match="camera.px"):
        load_camera(bad)


@pytest.mark.parametrize("ext", ["yaml", "xml"])
def test_opencv_omnidir(tmp_path, ext):
    p = tmp_path / f"omni.{ext}"
    D = np.array([[-0.12, 0.03, 1e-3, -5e-4]])
    write_fs(p, K=K, D=D, xi=0.85, image_width=640, image_height=480)
    cam = load_camera(p)
    assert type(cam) is UnifiedCamera and cam.xi == 0.85 and (cam.width, cam.height) == (640, 480)
    uv, _ = cv2.omnidir.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, 0.85, D)
    np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)
    np.testing.assert_allclose(cam.lift(uv[:, 0]), PTS / np.linalg.norm(PTS, axis=1, keepdims=True), atol=1e-9)


def test_opencv_fisheye_needs_the_model_name(tmp_path):
    p = tmp_path / "fish.yaml"
    D = np.array([[0.05, -0.01, 2e-3, -1e-4]])
    write_fs(p, camera_matrix=K, distortion_coefficients=D, image_width=640, image_height=480)
    with pytest.raises(CalibrationError, match="model"):
        load_camera(p)                                  # 4 coefficients: fisheye or pinhole?
    cam = load_camera(p, model="fisheye")
    assert type(cam) is FisheyeCamera
    uv, _ = cv2.fisheye.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)
    q = tmp_path / "fish2.xml"
    write_fs(q, model="fisheye", K=K, D=D, width=640, height=480)
    assert load_camera(q) == cam


def test_opencv_pinhole_radtan_k3(tmp_path):
    p = tmp_path / "pin.yaml"
    D = np.array([[-0.28, 0.09, 1e-3, -2e-3, -0.01]])
    write_fs(p, K=K, D=D, image_width=640, image_height=480)
    cam = load_camera(p)
    assert type(cam) is PerspectiveCamera and cam.k3 == -0.01 and cam.distorted
    uv, _ = cv2.projectPoints(PTS, np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)
    inside = (uv[:, 0, 0] > 0) & (uv[:, 0, 0] < 640) & (uv[:, 0, 1] > 0) & (uv[:, 0, 1] < 480)
    np.testing.assert_allclose(cam.lift(uv[inside, 0]),
                               (PTS / np.linalg.norm(PTS, axis=1, keepdims=True))[inside], atol=1e-9)
    q = tmp_path / "rational.yaml"
    write_fs(q, K=K, D=np.array([[-0.28, 0.09, 0, 0, 0, 0.1, 0, 0]]), image_width=640, image_height=480)
    with pytest.raises(CalibrationError, match="rational"):
        load_camera(q)


@pytest.mark.parametrize("nodes, match", [
    (dict(D=np.zeros((1, 5)), image_width=640, image_height=480), "camera matrix"),
    (dict(K=np.array([[400.0, 2.0, 320], [0, 400, 240], [0, 0, 1]]), image_width=640, image_height=480), "skew"),
    (dict(K=K), "image size"),
    (dict(K=K, xi=1.4, image_width=640, image_height=480), "xi"),
    (dict(K=K, D=np.zeros((1, 5)), xi=0.5, image_width=640, image_height=480), "omnidir"),
])
def test_opencv_bad_files(tmp_path, nodes, match):
    p = tmp_path / "bad.yaml"
    write_fs(p, **nodes)
    with pytest.raises(CalibrationError, match=match):
        load_camera(p)


def test_image_size_must_agree(tmp_path):
    p = tmp_path / "pin.yaml"
    write_fs(p, K=K, image_width=640, image_height=480)
    assert load_camera(p, width=640, height=480).width == 640
    with pytest.raises(CalibrationError, match="width"):
        load_camera(p, width=800)
    q = tmp_path / "nosize.yaml"
    write_fs(q, K=K)
    assert load_camera(q, width=1024, height=768).height == 768


KALIBR = """cam0:
  camera_model: {cm}
  intrinsics: {intr}
  distortion_model: {dm}
  distortion_coeffs: {dc}
  resolution: [752, 480]
  rostopic: /cam0/image_raw
"""


@pytest.mark.parametrize("cm, intr, dm, dc, cls", [
    ("pinhole", [458.6, 457.3, 367.2, 248.4], "radtan", [-0.28, 0.07, 1.9e-4, 1.8e-5], PerspectiveCamera),
    ("pinhole", [458.6, 457.3, 367.2, 248.4], "equidistant", [0.01, -0.02, 0.003, -0.001], FisheyeCamera),
    ("pinhole", [458.6, 457.3, 367.2, 248.4], "none", [], PerspectiveCamera),
    ("omni", [0.9, 350.0, 351.0, 376.0, 240.0], "radtan", [-0.2, 0.04, 1e-4, -1e-4], UnifiedCamera),
    ("omni", [1.0, 300.0, 300.0, 376.0, 240.0], "none", [], UnifiedCamera),
])
def test_kalibr_camchain(tmp_path, cm, intr, dm, dc, cls):
    p = tmp_path / "camchain.yaml"
    p.write_text(KALIBR.format(cm=cm, intr=intr, dm=dm, dc=dc))
    cam = load_camera(p)
    assert type(cam) is cls and (cam.width, cam.height) == (752, 480)
    if cm == "omni":
        Km = np.array([[intr[1], 0, intr[3]], [0, intr[2], intr[4]], [0, 0, 1]])
        D = np.array([dc or [0, 0, 0, 0]], float)
        uv, _ = cv2.omnidir.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), Km, intr[0], D)
        np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)
    elif dm == "equidistant":
        Km = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1]])
        uv, _ = cv2.fisheye.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), Km, np.array([dc]))
        np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)


@pytest.mark.parametrize("cm, intr, dm, dc, match", [
    ("omni", [0.9, 350.0, 351.0, 376.0, 240.0], "equidistant", [0.0, 0, 0, 0], "omni \\+ equidistant"),
    ("ds", [0.9, 0.5, 350.0, 351.0, 376.0, 240.0], "radtan", [0.1, 0, 0, 0], "ds \\+ radtan"),
    ("eucm", [0.5, 1.1, 350.0, 351.0, 376.0, 240.0], "equidistant", [0.1, 0, 0, 0], "eucm \\+ equidistant"),
    ("ds", [0.9, 350.0, 351.0, 376.0, 240.0], "none", [], "ds intrinsics"),
    ("pinhole", [458.6, 457.3, 367.2], "none", [], "intrinsics"),
    ("pinhole", [458.6, 457.3, 367.2, 248.4], "radtan", [0.1], "distortion_coeffs"),
])
def test_kalibr_unrepresentable(tmp_path, cm, intr, dm, dc, match):
    p = tmp_path / "camchain.yaml"
    p.write_text(KALIBR.format(cm=cm, intr=intr, dm=dm, dc=dc))
    with pytest.raises(CalibrationError, match=match):
        load_camera(p)
    with pytest.raises(CalibrationError, match="cam3"):
        load_camera(p, camera="cam3")


VISP = """<?xml version="1.0"?>
<root>
  <camera>
    <name>Camera</name>
    <image_width>640</image_width>
    <image_height>480</image_height>
    <model>
      <type>{type}</type>
      <px>810.5</px>
      <py>805.2</py>
      <u0>318.0</u0>
      <v0>242.5</v0>{extra}
    </model>
  </camera>
</root>
"""


def test_visp_xml(tmp_path):
    p = tmp_path / "camera.xml"
    p.write_text(VISP.format(type="perspectiveProjWithoutDistortion", extra=""))
    assert load_camera(p) == PerspectiveCamera(810.5, 805.2, 318.0, 242.5, 640, 480)
    q = tmp_path / "dist.xml"
    q.write_text(VISP.format(type="perspectiveProjWithDistortion", extra="<kud>0.1</kud><kdu>-0.1</kdu>"))
    with pytest.raises(CalibrationError, match="kud"):
        load_camera(q)
    r = tmp_path / "zero.xml"
    r.write_text(VISP.format(type="perspectiveProjWithDistortion", extra="<kud>0</kud><kdu>0</kdu>"))
    assert load_camera(r) == PerspectiveCamera(810.5, 805.2, 318.0, 242.5, 640, 480)


@pytest.mark.parametrize("name, content, match", [
    ("missing.yaml", None, "no such"),
    ("garbage.bin", b"\x00\x01\x02", "unknown calibration format"),
    ("broken.xml", b"<root><camera>", "malformed XML"),
    ("broken.toml", b"[camera\npx = ", "TOML"),
    ("other.xml", b"<foo/>", "unknown XML"),
    ("notkalibr.yaml", b"foo: 1\n", "cam0"),
])
def test_unreadable_files(tmp_path, name, content, match):
    p = tmp_path / name
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(CalibrationError, match=match):
        load_camera(p)


def test_camera_from_opencv_direct():
    cam = camera_from_opencv(K, [0.0, 0.0, 0.0, 0.0], xi=0.5, width=640, height=480)
    assert type(cam) is UnifiedCamera and cam.ax == pytest.approx(420.0) and not cam.distorted
