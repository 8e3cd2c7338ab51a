import itertools
from dataclasses import replace

import cv2
import numpy as np
import pytest

from recon.calibration import read_any, read_easymocap, read_middlebury, read_toml, write_easymocap
from recon.camera import ring
from recon.errors import InputError

from conftest import shared


@pytest.fixture
def cams():
    c = ring(3, width=640, height=480)
    return [replace(c[0], dist=np.array([-0.2, 0.05, 0.001, -0.002, 0.0]))] + c[1:]


def test_easymocap_round_trip(cams, tmp_path):
    intri, extri = write_easymocap(cams, tmp_path)
    back = read_easymocap(intri, extri)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back):
        assert np.allclose(a.K, b.K) and np.allclose(a.R, b.R, atol=1e-12)
        assert np.allclose(a.t, b.t, atol=1e-9) and np.allclose(a.dist, b.dist)
        assert (a.width, a.height) == (b.width, b.height)
    # T is stored in metres, as EasyMocap does
    fs = cv2.FileStorage(str(extri), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode(f"T_{cams[0].name}").mat().ravel() * 1000, cams[0].t)


def test_easymocap_with_rodrigues_only(tmp_path):
    """An EasyMocap file as its own tools write it: YAML 1.0, R as a Rodrigues vector, no Rot."""
    (tmp_path / "intri.yml").write_text("""%YAML:1.0
---
names:
   - "01"
K_01: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1000., 0., 320., 0., 1000., 240., 0., 0., 1. ]
dist_01: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0.1, 0., 0., 0., 0. ]
""")
    (tmp_path / "extri.yml").write_text("""%YAML:1.0
---
names:
   - "01"
R_01: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0., 0.5, 0. ]
T_01: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.1, -0.2, 3.0 ]
""")
    with pytest.raises(InputError, match="no image size"):
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    (c,) = read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml", image_size=(640, 480))
    assert np.allclose(c.R, cv2.Rodrigues(np.array([0, 0.5, 0.0]))[0])
    assert np.allclose(c.t, [100, -200, 3000])
    assert c.dist[0] == 0.1


def _write_extri(path, cams, entries):
    """An extri.yml of the cameras' names and, for each camera ``c``, ``entries(c)``: {key: matrix}
    written as ``key_<name>`` (with T in metres, as EasyMocap writes it)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for c in cams:
        fs.write("", c.name)
    fs.endWriteStruct()
    for c in cams:
        for key, value in {**entries(c), "T": c.t.reshape(3, 1) / 1000}.items():
            fs.write(f"{key}_{c.name}", value)
    fs.release()


def test_bad_rotation_names_the_file(cams, tmp_path):
    write_easymocap(cams, tmp_path)
    _write_extri(tmp_path / "extri.yml", cams, lambda c: {"Rot": c.R * 1.5})   # scaled: not a rotation
    with pytest.raises(InputError, match=r"extri\.yml.*not a rotation"):
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")


def test_easymocap_rot_matrix_wins_over_a_disagreeing_rodrigues_and_a_folder_reads_metres(cams, tmp_path):
    """EasyMocap writes both R_ (Rodrigues) and Rot_ (the matrix): where they disagree the matrix
    is taken. A calibration folder given to ``read_any`` holds T in metres (EasyMocap's unit)."""
    write_easymocap(cams, tmp_path)
    for a, b in zip(cams, read_any(tmp_path)):
        assert np.allclose(a.centre, b.centre, atol=1e-6)             # mm, from metres in the file
    _write_extri(tmp_path / "extri.yml", cams, lambda c: {"R": np.array([[0.0], [0.4], [0.1]]), "Rot": c.R})  # R_ another rotation
    for a, b in zip(cams, read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")):
        assert np.allclose(a.R, b.R, atol=1e-9)


def test_missing_and_mismatched_files(cams, tmp_path):
    with pytest.raises(InputError, match="missing"):
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    write_easymocap(cams, tmp_path)
    write_easymocap(cams[:2], tmp_path / "two")
    with pytest.raises(InputError, match="differ"):
        read_easymocap(tmp_path / "intri.yml", tmp_path / "two" / "extri.yml")


def test_anipose_toml(tmp_path, cams):
    c = cams[0]
    rvec = cv2.Rodrigues(c.R)[0].ravel()
    text = "\n".join([
        "[cam_0]", 'name = "A"', f"size = [ {c.width}, {c.height},]",
        f"matrix = {np.round(c.K, 6).tolist()}", f"distortions = {c.dist[:4].tolist()}",
        f"rotation = {rvec.tolist()}", f"translation = {(c.t / 1000).tolist()}",
        "", "[metadata]", "adjusted = false", "error = 0.3", ""])
    (tmp_path / "calibration.toml").write_text(text)
    (a,) = read_toml(tmp_path / "calibration.toml")
    assert a.name == "A" and np.allclose(a.R, c.R, atol=1e-9) and np.allclose(a.t, c.t, atol=1e-6)
    X = np.array([[100.0, -50.0, 1200.0]])
    assert np.allclose(a.project(X), replace(c, dist=np.r_[c.dist[:4], 0]).project(X), atol=1e-3)
    assert read_any(tmp_path / "calibration.toml")[0].name == "A"
    # the same file written in millimetres and in centimetres, read with its units
    for units, per_m in (("mm", 1000.0), ("cm", 100.0)):
        (tmp_path / f"{units}.toml").write_text(text.replace(f"translation = {(c.t / 1000).tolist()}",
                                                             f"translation = {(c.t / 1000 * per_m).tolist()}"))
        (b,) = read_toml(tmp_path / f"{units}.toml", units=units)
        assert np.allclose(b.t, c.t, atol=1e-6), units
    (tmp_path / "broken.toml").write_text("[cam_0]\nmatrix = [[1,0,0],[0,1,0],[0,0,1]]\n")
    with pytest.raises(InputError, match="broken.toml"):
        read_toml(tmp_path / "broken.toml")


def _dino_bbox():
    lo = np.array([-0.061897, -0.018874, -0.057845]) * 1000  # README, metres -> mm
    hi = np.array([0.010897, 0.068227, 0.015495]) * 1000
    return np.array(list(itertools.product(*zip(lo, hi))))


def test_middlebury_bbox_covers_foreground_in_every_view():
    folder = shared("middlebury", "dinoSparseRing")
    cams = read_middlebury(folder / "dinoSR_par.txt")
    assert len(cams) == 16 and all((c.width, c.height) == (640, 480) for c in cams)
    corners = _dino_bbox()
    centre = corners.mean(0)
    for c in cams:
        img = cv2.imread(str(folder / f"{c.name}.png"))
        # the README's recipe: threshold at 0.19, dilate by 10 px, erode by 7 px
        fg = (img.max(axis=2) / 255.0 > 0.19).astype(np.uint8)
        fg = cv2.erode(cv2.dilate(fg, np.ones((21, 21), np.uint8)), np.ones((15, 15), np.uint8)).astype(bool)
        uv = c.project(corners)
        assert c.in_image(c.project(centre)), c.name
        box = np.zeros(fg.shape, np.uint8)
        cv2.fillConvexPoly(box, cv2.convexHull(np.rint(uv).astype(np.int32)), 1)
        box = box.astype(bool)
        assert box.sum() > 0.5 * cv2.contourArea(cv2.convexHull(uv.astype(np.float32)))  # mostly inside the image
        covered = (fg & box).sum() / fg.sum()
        assert covered > 0.995, (c.name, covered)
        # and it is tight: the object fills a good part of its projected box
        assert (fg & box).sum() / box.sum() > 0.25, c.name


def test_middlebury_bad_line(tmp_path):
    (tmp_path / "x_par.txt").write_text("1\nimg.png 1 0 0\n")
    with pytest.raises(InputError, match="line 2"):
        read_middlebury(tmp_path / "x_par.txt", image_size=(10, 10))


def test_distortion_of_one_to_three_values_is_refused_not_padded(cams, tmp_path):
    with pytest.raises(ValueError, match="3 distortion coefficients"):
        replace(cams[0], dist=np.array([0.1, 0.01, 0.001]))
    with pytest.raises(ValueError, match="non-finite distortion"):
        replace(cams[0], dist=np.array([0.1, np.nan, 0, 0]))
    assert np.array_equal(replace(cams[0], dist=np.array([0.1, 0.01, 0.0, 0.0])).dist, [0.1, 0.01, 0, 0, 0])
    write_easymocap(cams, tmp_path)
    text = (tmp_path / "intri.yml").read_text()
    name = cams[0].name
    i = text.index(f"dist_{name}:")
    j = text.index("data:", i)
    k = text.index("]", j)
    bad = text[:i] + f"dist_{name}: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n   data: [ 0.1, 0.01, 0.001 ]" + text[k + 1:]
    (tmp_path / "intri.yml").write_text(bad)
    with pytest.raises(InputError, match="intri.yml.*3 distortion coefficients"):
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")


def _opencv_projection(c, X):
    rvec = cv2.Rodrigues(np.asarray(c.R))[0]
    return cv2.projectPoints(np.asarray(X, np.float64), rvec, np.asarray(c.t, np.float64), np.asarray(c.K), np.asarray(c.dist))[0][:, 0]


def _subject_points():
    return np.array([[0.0, 0.0, 1000.0], [150.0, -80.0, 300.0], [-120.0, 60.0, 1700.0], [40.0, 200.0, 900.0]])


def test_qualisys_qca_from_the_format_description(tmp_path, cams):
    """A .qca.txt written from Qualisys' layout (fov_video window, intrinsics in 1/64 pixel and
    relative to the sensor, the centre in mm, the rotation's rows being OpenCV's turned half a
    turn about x), one camera with a video window offset on its sensor and one marker-only camera:
    the cameras read back project as cv2.projectPoints does with the originals."""
    cams = [replace(cams[1], dist=np.array([-0.1, 0.02, 0.0005, -0.0003, 0.001]))] + cams[:1] + cams[2:]
    rows, offsets = [], [(0, 0), (16, 8), (0, 0)]
    for i, (c, (left, top)) in enumerate(zip(cams, offsets)):
        M = np.diag([1.0, -1.0, -1.0]) @ c.R
        k1, k2, p1, p2, k3 = c.dist
        r = " ".join(f'r{a + 1}{b + 1}="{M[a, b]}"' for a in range(3) for b in range(3))
        x, y, z = c.centre
        rows.append(f'''<camera active="1" model="Miqus Video" serial="cam{i + 1}">
  <fov_video left="{left}" top="{top}" right="{left + c.width - 1}" bottom="{top + c.height - 1}"/>
  <transform x="{x}" y="{y}" z="{z}" {r}/>
  <intrinsic focalLengthU="{c.K[0, 0] * 64}" focalLengthV="{c.K[1, 1] * 64}" centerPointU="{(c.K[0, 2] + left) * 64}"
   centerPointV="{(c.K[1, 2] + top) * 64}" skew="0" radialDistortion1="{k1}" radialDistortion2="{k2}"
   radialDistortion3="{k3}" tangentalDistortion1="{p1}" tangentalDistortion2="{p2}"/>
</camera>''')
    rows.append('<camera model="Miqus M3" serial="marker9"><fov_video left="0" top="0" right="9" bottom="9"/></camera>')
    (tmp_path / "take.qca.txt").write_text('<?xml version="1.0"?>\n<calibration><cameras>' + "\n".join(rows)
                                           + "</cameras></calibration>\n")
    got = read_any(tmp_path / "take.qca.txt")
    assert [c.name for c in got] == ["cam1", "cam2", "cam3"]
    X = _subject_points()
    for a, c in zip(got, cams):
        assert (a.width, a.height) == (c.width, c.height)
        assert np.allclose(a.centre, c.centre, atol=1e-6)
        assert np.allclose(a.project(X), _opencv_projection(c, X), atol=1e-4)
    from recon.calibration import find_calibration

    assert find_calibration(tmp_path) == tmp_path / "take.qca.txt"
    (tmp_path / "bad.qca.txt").write_text(rows[0].replace('focalLengthU="', 'focalLengthU="x'))
    with pytest.raises(InputError, match="bad.qca.txt"):
        read_any(tmp_path / "bad.qca.txt")


def test_vicon_xcp_from_the_format_description(tmp_path, cams):
    """A .xcp written from Vicon's layout (SENSOR_SIZE, PIXEL_ASPECT_RATIO, a keyframe with the
    focal length in pixels, the world-to-camera rotation as a quaternion x y z w, the centre in
    mm, VICON_RADIAL2 = model cx cy k1 k2 k3) with a marker-only camera: the video cameras read
    back project as cv2.projectPoints does with the originals."""
    from scipy.spatial.transform import Rotation

    cams = [replace(c, dist=np.array([-0.08 * (i + 1), 0.01, 0.0, 0.0, 0.002]),
                    K=np.array([[c.K[0, 0], 0, c.K[0, 2]], [0, c.K[0, 0] * 0.98, c.K[1, 2]], [0, 0, 1]]))
            for i, c in enumerate(cams)]
    rows = ['<Camera DEVICEID="2100" TYPE="T160" SENSOR_SIZE="4704 3456" PIXEL_ASPECT_RATIO="1">'
            '<KeyFrames><KeyFrame FOCAL_LENGTH="5000" PRINCIPAL_POINT="2352 1728" ORIENTATION="0 0 0 1" '
            'POSITION="0 0 3000"/></KeyFrames></Camera>']
    for i, c in enumerate(cams):
        q = Rotation.from_matrix(np.asarray(c.R)).as_quat()
        k1, k2, _, _, k3 = c.dist
        rows.append(f'''<Camera DEVICEID="vue{i}" TYPE="VueVideo" SENSOR_SIZE="{c.width} {c.height}"
 PIXEL_ASPECT_RATIO="{c.K[0, 0] / c.K[1, 1]}"><KeyFrames><KeyFrame FOCAL_LENGTH="{c.K[0, 0]}"
 PRINCIPAL_POINT="{c.K[0, 2]} {c.K[1, 2]}" ORIENTATION="{' '.join(str(float(v)) for v in q)}"
 POSITION="{' '.join(str(float(v)) for v in c.centre)}" VICON_RADIAL2="ThirdOrder {c.K[0, 2]} {c.K[1, 2]} {k1} {k2} {k3}"
 WORLD_ERROR="0.2"/></KeyFrames></Camera>''')
    (tmp_path / "session.xcp").write_text('<?xml version="1.0"?>\n<Cameras VERSION="1.0">' + "\n".join(rows) + "</Cameras>\n")
    got = read_any(tmp_path / "session.xcp")
    assert [c.name for c in got] == ["vue0", "vue1", "vue2"]
    X = _subject_points()
    for a, c in zip(got, cams):
        assert np.allclose(a.centre, c.centre, atol=1e-6)
        assert np.allclose(a.project(X), _opencv_projection(c, X), atol=1e-4)
    # a quaternion scaled by 1e200 is the same rotation (its norm would overflow)
    import re

    big = re.sub(r'ORIENTATION="([^"]*)"', lambda m: 'ORIENTATION="' + " ".join(str(float(v) * 1e200) for v in m.group(1).split()) + '"',
                 (tmp_path / "session.xcp").read_text())
    (tmp_path / "big.xcp").write_text(big)
    assert all(np.allclose(a.R, b.R, atol=1e-12) for a, b in zip(read_any(tmp_path / "big.xcp"), got))
    (tmp_path / "cm.xcp").write_text((tmp_path / "session.xcp").read_text())
    assert np.allclose(read_any(tmp_path / "cm.xcp", units="cm")[1].centre, cams[1].centre * 10, atol=1e-5)
    (tmp_path / "bad.xcp").write_text("<Cameras><Camera DEVICEID='a'/></Cameras>")
    with pytest.raises(InputError, match="bad.xcp"):
        read_any(tmp_path / "bad.xcp")


def test_opencap_pickles_from_the_format_description(tmp_path, cams):
    """An OpenCap session (``Videos/<Cam>/cameraIntrinsicsExtrinsics.pickle``: intrinsicMat,
    distortion (1, 5), rotation and translation (3, 1) mm world to camera, imageSize as height,
    width) read back projects as cv2.projectPoints does with the originals; a pickle that would
    build anything but arrays is refused without being run, naming its file."""
    import os
    import pickle

    from recon.calibration import find_calibration

    cams = [replace(cams[0], dist=np.array([-0.1, 0.02, 0.0005, -0.0003, 0.001]))] + cams[1:]
    for i, c in enumerate(cams):
        d = tmp_path / "session" / "Videos" / f"Cam{i}"
        d.mkdir(parents=True)
        with open(d / "cameraIntrinsicsExtrinsics.pickle", "wb") as f:
            pickle.dump({"intrinsicMat": np.asarray(c.K), "distortion": np.asarray(c.dist)[None],
                         "rotation": np.asfortranarray(c.R), "translation": np.asarray(c.t)[:, None],
                         "imageSize": np.array([[c.height], [c.width]]), "rotation_EulerAngles": np.zeros((3, 1))}, f,
                        protocol=(2, 4, 5)[i % 3])                 # Python 2's protocol, 3's default, out-of-band's
    found = find_calibration(tmp_path / "session")
    assert found == tmp_path / "session" / "Videos" / "Cam0" / "cameraIntrinsicsExtrinsics.pickle"
    got = read_any(tmp_path / "session")
    assert [c.name for c in got] == [f"Cam{i}" for i in range(len(cams))]
    X = _subject_points()
    for a, c in zip(got, cams):
        assert (a.width, a.height) == (c.width, c.height)
        assert np.allclose(a.project(X), _opencv_projection(c, X), atol=1e-6)
    with pytest.raises(InputError, match="apart"):           # mm read as metres: refused by the spread check
        read_any(found, units="m")

    assert [c.name for c in read_any(found.parent)] == [c.name for c in got]    # one camera's folder: the session

    class Evil:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "ran"),))

    class Raw:      # numpy.ndarray over raw bytes as object pointers: would crash the process if built
        def __reduce__(self):
            return (np.ndarray, ((1,), np.dtype("O"), b"A" * 8))
    bad = tmp_path / "session" / "Videos" / "Cam1" / "cameraIntrinsicsExtrinsics.pickle"
    for evil, why in ((Evil(), "does not hold"), (Raw(), "called directly"), (np.array([object()]), "does not hold"),
                      (np.zeros(2, [("a", "f8")]), "fields")):
        bad.write_bytes(pickle.dumps({"intrinsicMat": evil}))
        with pytest.raises(InputError, match=f"Cam1.*{why}"):
            read_any(tmp_path / "session")
    assert not (tmp_path / "ran").exists()
    bad.write_bytes(pickle.dumps({"intrinsicMat": np.eye(3)}))
    with pytest.raises(InputError, match="missing 'distortion'"):
        read_any(tmp_path / "session")
