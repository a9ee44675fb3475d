"""Camera calibration import (spherevs.imaging.calibration_io): each loader on files written here."""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spherevs.cameras import (DoubleSphereCamera, EUCMCamera, FisheyeCamera, PerspectiveCamera, UnifiedCamera,
                              camera_from_config)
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
    write_fs(q, K=K, D=np.array([[-0.28, 0.09, 0, 0, 0, 0.1, 0, 0, 0.01, 0, 0, 0]]), image_width=640,
             image_height=480)
    with pytest.raises(CalibrationError, match="thin"):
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


# -- Kalibr ds / eucm ---------------------------------------------------------------------------------
def _ds_paper(X, xi, alpha, fu, fv, pu, pv):
    """Usenko et al. 2018's double sphere projection, written out here."""
    x, y, z = X.T
    d1 = np.sqrt(x * x + y * y + z * z)
    d2 = np.sqrt(x * x + y * y + (xi * d1 + z) ** 2)
    den = alpha * d2 + (1 - alpha) * (xi * d1 + z)
    return np.stack([fu * x / den + pu, fv * y / den + pv], -1)


def _eucm_paper(X, alpha, beta, fu, fv, pu, pv):
    x, y, z = X.T
    den = alpha * np.sqrt(beta * (x * x + y * y) + z * z) + (1 - alpha) * z
    return np.stack([fu * x / den + pu, fv * y / den + pv], -1)


def test_kalibr_ds_and_eucm(tmp_path):
    p = tmp_path / "ds.yaml"
    intr = [-0.21, 0.58, 348.0, 349.5, 376.2, 240.1]
    p.write_text(KALIBR.format(cm="ds", intr=intr, dm="none", dc=[]))
    cam = load_camera(p)
    assert type(cam) is DoubleSphereCamera and (cam.xi, cam.alpha, cam.width) == (-0.21, 0.58, 752)
    np.testing.assert_allclose(cam.project(PTS), _ds_paper(PTS, *intr), rtol=1e-12)
    q = tmp_path / "eucm.yaml"
    intr = [0.61, 1.07, 350.0, 351.0, 376.0, 240.0]
    q.write_text(KALIBR.format(cm="eucm", intr=intr, dm="none", dc=[]))
    cam = load_camera(q)
    assert type(cam) is EUCMCamera and (cam.alpha, cam.beta, cam.height) == (0.61, 1.07, 480)
    np.testing.assert_allclose(cam.project(PTS), _eucm_paper(PTS, *intr), rtol=1e-12)
    # beta = 1 is cv2.omnidir with xi = alpha / (1 - alpha) and the focal lengths / (1 - alpha)
    r = tmp_path / "eucm1.yaml"
    intr = [0.4, 1.0, 350.0, 351.0, 376.0, 240.0]
    r.write_text(KALIBR.format(cm="eucm", intr=intr, dm="none", dc=[]))
    Km = np.array([[350.0 / 0.6, 0, 376.0], [0, 351.0 / 0.6, 240.0], [0, 0, 1]])
    uv, _ = cv2.omnidir.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), Km, 0.4 / 0.6, np.zeros(4))
    np.testing.assert_allclose(load_camera(r).project(PTS), uv[:, 0], atol=1e-8)


# -- ROS camera_info ----------------------------------------------------------------------------------
CAMINFO = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: {K}
distortion_model: {dm}
distortion_coefficients:
  rows: 1
  cols: {n}
  data: {D}
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [420, 0, 322.5, 0, 0, 418, 241.5, 0, 0, 0, 1, 0]
"""


def _yaml_list(v):
    """A YAML flow list of numbers (NaN as ``.nan``) or strings."""
    return "[" + ", ".join(".nan" if isinstance(x, float) and x != x else str(x) for x in v) + "]"


def _caminfo(tmp_path, dm, D, Kf=K, name="camera_info.yaml"):
    p = tmp_path / name
    flat = Kf.ravel().tolist() if isinstance(Kf, np.ndarray) else [x for row in Kf for x in row]
    p.write_text(CAMINFO.format(K=_yaml_list(flat), dm=dm, n=len(D), D=_yaml_list(D)))
    return p


@pytest.mark.parametrize("dm, D", [
    ("plumb_bob", [-0.28, 0.09, 1e-3, -2e-3, -0.01]),
    ("plumb_bob", [0.0, 0.0, 0.0, 0.0, 0.0]),
    ("rational_polynomial", [-0.28, 0.09, 1e-3, -2e-3, -0.01, 0.0, 0.0, 0.0]),
    ("rational_polynomial", [2.1, 0.35, 1e-3, -2e-3, 0.01, 2.4, 0.9, 0.05]),
])
def test_camera_info_pinhole_matches_cv2_project_points(tmp_path, dm, D):
    cam = load_camera(_caminfo(tmp_path, dm, D))
    assert type(cam) is PerspectiveCamera and (cam.width, cam.height) == (640, 480)
    uv, _ = cv2.projectPoints(PTS, np.zeros(3), np.zeros(3), K, np.array(D))
    np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)
    inside = cam.in_image(uv[:, 0])                                 # and the lift inverts it (Newton)
    np.testing.assert_allclose(cam.lift(uv[inside, 0]),
                               (PTS / np.linalg.norm(PTS, axis=1, keepdims=True))[inside], atol=1e-9)


def test_camera_info_equidistant_matches_cv2_fisheye(tmp_path):
    D = [0.05, -0.01, 2e-3, -1e-4]
    cam = load_camera(_caminfo(tmp_path, "equidistant", D))
    assert type(cam) is FisheyeCamera
    uv, _ = cv2.fisheye.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.array(D))
    np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)


@pytest.mark.parametrize("dm, D, Kf, match", [
    ("rational_polynomial", [0.0, 0.0, 0, 0, 0, 3.0, 0.0, 0.0], K, "folds back"),
    ("plumb_bob", [-0.9, 0.0, 0, 0, 0], K, "folds back"),
    ("plumb_bob", [0.0] * 5, [[420.0, 1.5, 322.5], [0, 418.0, 241.5], [0, 0, 1]], "skew"),
    ("plumb_bob", [0.0] * 3, K, "plumb_bob"),
    ("equidistant", [0.0] * 5, K, "equidistant"),
    ("fov", [0.9], K, "fov"),
    ("plumb_bob", [0.0, "abc", 0, 0, 0], K, r"distortion_coefficients\.data\[1\]"),
    ("plumb_bob", [0.0] * 5, [[420.0, 0, 322.5], [0, 418.0, 241.5], [0, 0]], r"camera_matrix\.data"),
    ("plumb_bob", [0.0] * 5, [[420.0, 0, 322.5], [0, float("nan"), 241.5], [0, 0, 1]], "finite"),
])
def test_camera_info_refused(tmp_path, dm, D, Kf, match):
    with pytest.raises(CalibrationError, match=match):
        load_camera(_caminfo(tmp_path, dm, D, Kf))


def test_camera_info_is_not_taken_for_a_kalibr_camchain(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [400, 0, 320, 0, "
                 "400, 240, 0, 0, 1]}\ndistortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, "
                 "data: [0, 0, 0, 0, 0]}\n")
    assert load_camera(p) == PerspectiveCamera(400.0, 400.0, 320.0, 240.0, 640, 480)
    p.write_text(p.read_text().replace("image_width: 640", "image_width: abc"))
    with pytest.raises(CalibrationError, match="image_width"):
        load_camera(p)


# -- ViSP Kannala-Brandt ------------------------------------------------------------------------------
def test_visp_kannala_brandt_matches_cv2_fisheye(tmp_path):
    k = [-0.0029734, 0.0352854, -0.032205, 0.0044467]
    extra = "".join(f"<k{i + 1}>{v}</k{i + 1}>" for i, v in enumerate(k)) + "<k5>0</k5>"
    p = tmp_path / "kb.xml"
    p.write_text(VISP.format(type="ProjWithKannalaBrandtDistortion", extra=extra))
    cam = load_camera(p)
    assert type(cam) is FisheyeCamera and (cam.width, cam.height) == (640, 480)
    Km = np.array([[810.5, 0, 318.0], [0, 805.2, 242.5], [0, 0, 1]])
    uv, _ = cv2.fisheye.projectPoints(PTS.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), Km, np.array(k))
    np.testing.assert_allclose(cam.project(PTS), uv[:, 0], atol=1e-8)
    q = tmp_path / "kb5.xml"
    q.write_text(VISP.format(type="ProjWithKannalaBrandtDistortion", extra=extra.replace("<k5>0", "<k5>0.1")))
    with pytest.raises(CalibrationError, match="k5"):
        load_camera(q)


# -- robustness (issue 10 item 1) -----------------------------------------------------------------------
@pytest.mark.parametrize("name, content, match", [
    ("empty.yaml", b"", "empty"),
    ("blank.xml", b"  \n\n", "empty"),
    ("fs.yaml", b"%YAML:1.0\nK: !!opencv-matrix\n  rows: 3\n  cols: [\n", "malformed OpenCV"),
    ("fs2.yaml", b"%YAML:1.0\n\x00\x01garbage\xff\xfe", "UTF-8"),
    ("fs3.yaml", b"%YAML:1.0\n", "camera matrix|OpenCV"),
    ("fs4.xml", b"<?xml version='1.0'?><opencv_storage><K type_id='opencv-matrix'><rows>3</rows></K>"
                b"</opencv_storage>", "OpenCV|camera matrix"),
    ("huge.yaml", b"%YAML:1.0\nK: !!opencv-matrix\n  rows: 100000\n  cols: 100000\n  dt: d\n  data: [1]\n",
     "camera matrix"),
    ("bin.yaml", bytes(range(256)) * 4, "UTF-8"),
    ("nul.yaml", b"cam0:\x00\n", "binary"),
    ("bomb.xml", b"<?xml version='1.0'?><!DOCTYPE r [<!ENTITY a 'aaaa'>]><root><camera>&a;</camera></root>",
     "DOCTYPE"),
    ("deep.yaml", b"cam0: " + b"[" * 5000 + b"]" * 5000 + b"\n", "cam0|YAML|nested"),
    ("deep.toml", b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n", "TOML"),
    ("k.yaml", KALIBR.format(cm="pinhole", intr='"abc"', dm="none", dc=[]).encode(), r"cam0\.intrinsics"),
    ("k2.yaml", KALIBR.format(cm="pinhole", intr="[1, 2, 3, abc]", dm="none", dc=[]).encode(),
     r"cam0\.intrinsics\[3\]"),
    ("k3.yaml", KALIBR.format(cm="pinhole", intr=[400, 400, 320, 240], dm="none", dc=[]).replace(
        "[752, 480]", "[abc, 480]").encode(), r"cam0\.resolution\[0\]"),
    ("k4.yaml", KALIBR.format(cm="pinhole", intr=[400, 400, 320, 240], dm="none", dc=[]).replace(
        "[752, 480]", "[752.5, 480]").encode(), "whole number"),
    ("k5.yaml", KALIBR.format(cm="pinhole", intr="[.nan, 400, 320, 240]", dm="none", dc=[]).encode(), "finite"),
    ("k6.yaml", KALIBR.format(cm="pinhole", intr="[1e400, 400, 320, 240]", dm="none", dc=[]).encode(), "finite"),
    ("k7.yaml", KALIBR.format(cm="pinhole", intr="[1e300, 400, 320, 240]", dm="none", dc=[]).encode(), "outside"),
    ("k8.yaml", KALIBR.format(cm="pinhole", intr=[400, 400, 320, 240], dm="equidistant",
                              dc="[1e308, 0, 0, 0]").encode(), "outside|overflow"),
    ("k9.yaml", KALIBR.format(cm="pinhole", intr=[400, 400, 320, 240], dm="equidistant",
                              dc="[-50.0, 0, 0, 0]").encode(), "not increasing"),
    ("k10.yaml", b"cam0: 5\n", "cam0"),
    ("k11.yaml", KALIBR.format(cm=5, intr=[400, 400, 320, 240], dm="none", dc=[]).encode(), "camera_model"),
    ("f.toml", b'[camera]\nmodel = "fisheye"\npx = 300.0\npy = 300.0\nu0 = 320.0\nv0 = 240.0\nk1 = 1e308\n',
     "overflow"),
])
def test_bad_files_give_one_calibration_error_line(tmp_path, name, content, match):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(CalibrationError, match=match) as info:
        load_camera(p)
    msg = str(info.value)
    assert "\n" not in msg and str(p) in msg and len(msg) <= 300


def test_fisheye_overflow_in_opencv_file(tmp_path):
    p = tmp_path / "fish.yaml"
    for k1, match in ((1e308, "not finite or beyond"), (float("inf"), "not finite"), (-50.0, "not increasing")):
        write_fs(p, model="fisheye", K=K, D=np.array([[k1, 0.0, 0.0, 0.0]]), image_width=640, image_height=480)
        with pytest.raises(CalibrationError, match=match):
            load_camera(p)
    q = tmp_path / "fish.toml"                          # below the file bound, but theta_d overflows
    q.write_text('[camera]\nmodel = "fisheye"\npx = 300.0\npy = 300.0\nu0 = 320.0\nv0 = 240.0\nk2 = 1e305\n')
    with pytest.raises(CalibrationError, match="overflow"):
        load_camera(q)


def test_not_a_regular_file_or_too_large(tmp_path):
    with pytest.raises(CalibrationError, match="file name"):
        load_camera(5)
    with pytest.raises(CalibrationError, match="regular file"):
        load_camera("/dev/zero")
    with pytest.raises(CalibrationError, match="regular file"):
        load_camera(tmp_path)
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * ((1 << 20) + 1))
    with pytest.raises(CalibrationError, match="limit"):
        load_camera(big)


# -- fuzz: generated bad files never escape as another exception ---------------------------------------
_TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=200)
_NUMS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30), st.booleans(),
                  st.text(max_size=5), st.none(), st.lists(st.floats(), max_size=3))


def _kalibr_doc(cm, intr, dm, dc, res):
    return f"cam0:\n  camera_model: {cm}\n  intrinsics: {intr}\n  distortion_model: {dm}\n" \
           f"  distortion_coeffs: {dc}\n  resolution: {res}\n"


def _caminfo_doc(k, dm, d, w):
    return f"image_width: {w}\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: {k}\n" \
           f"distortion_model: {dm}\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {d}\n"


_VALUES = st.one_of(_NUMS.map(repr), st.lists(_NUMS, max_size=12).map(repr), _TEXT)
_FILES = st.one_of(
    st.tuples(st.just("cam.yaml"), st.builds(_kalibr_doc, st.sampled_from(["pinhole", "omni", "ds", "eucm", "x"]),
                                             _VALUES, st.sampled_from(["none", "radtan", "equidistant", "fov"]),
                                             _VALUES, _VALUES)),
    st.tuples(st.just("info.yaml"), st.builds(_caminfo_doc, _VALUES, st.sampled_from(
        ["plumb_bob", "rational_polynomial", "equidistant", "x"]), _VALUES, _VALUES)),
    st.tuples(st.sampled_from(["a.yaml", "a.xml", "a.toml", "a.txt"]), _TEXT),
    st.tuples(st.sampled_from(["fs.yaml", "fs.xml"]), st.builds(
        lambda body: "%YAML:1.0\n" + body, _TEXT)),
    st.tuples(st.just("v.xml"), st.builds(
        lambda t, v: VISP.format(type=t, extra=f"<k1>{v}</k1>").replace("810.5", v), st.sampled_from(
            ["perspectiveProjWithoutDistortion", "ProjWithKannalaBrandtDistortion", "x"]), _VALUES)),
    st.tuples(st.just("c.toml"), st.builds(lambda m, v: f'[camera]\nmodel = "{m}"\npx = {v}\npy = 300.0\n'
                                           f'u0 = 1.0\nv0 = 1.0\n', st.sampled_from(
                                               ["fisheye", "eucm", "double_sphere", "unified"]), _VALUES)),
    st.tuples(st.sampled_from(["b.yaml", "b.xml", "b.toml"]), st.binary(max_size=200)),
)


@settings(max_examples=300, deadline=None)
@given(_FILES)
def test_fuzzed_calibration_files_give_calibration_error_or_a_camera(tmp_path_factory, f):
    name, content = f
    p = tmp_path_factory.mktemp("fuzz") / name
    p.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8", "surrogatepass"))
    try:
        cam = load_camera(p, width=640, height=480) if name.startswith("fs") else load_camera(p)
    except CalibrationError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(str(p)) and len(msg) <= 300
    else:
        cam.validate()
        assert np.all(np.isfinite(cam.project(np.array([0.0, 0.0, 1.0]))))
