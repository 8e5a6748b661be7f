"""``leafkit calibrate`` with bad input: one error line (exit 2) or a rejected view, never a traceback,
and no output written when the run fails."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from leafkit import calib_io, cli, lidar
from leafkit import calibration as cal
from leafkit.camera import CameraModel
from leafkit.errors import CalibrationError, DataNotFound, FileFormatError, InvalidParameter


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    out = tmp_path_factory.mktemp("boards")
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "6", "--seed", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def lidar_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("lidar")
    assert cli.main(["calibrate", "synth", "--lidar", "--out", str(out), "--n", "8", "--seed", "4"]) == 0
    truth = json.loads((out / "truth.json").read_text())
    cam = out / "cam.yaml"
    calib_io.thesis_p2_d2().to_file(cam)
    images = [str(out / v["image"]) for v in truth["views"]]
    clouds = [str(out / v["cloud"]) for v in truth["views"]]
    return cam, images, clouds


def _intrinsics(*images, out, extra=()):
    return cli.main(
        ["calibrate", "intrinsics", *map(str, images), "--board", "9x6", "--square", "0.025", "--out", str(out), *extra]
    )


def _extrinsic(cam, images, clouds, out, extra=()):
    return cli.main(
        [
            "calibrate",
            "extrinsic",
            "--camera",
            str(cam),
            "--images",
            *images,
            "--clouds",
            *clouds,
            "--board",
            "7x5",
            "--square",
            "0.1",
            "--out",
            str(out),
            *extra,
        ]
    )


def _one_error_line(capsys, *words):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# ---------------------------------------------------------------------- 1. images too small, board sizes
def test_tiny_images_are_rejected_views_not_an_abort(boards, tmp_path, capsys):
    tiny, thin, small_blank = tmp_path / "tiny.png", tmp_path / "thin.png", tmp_path / "blank320.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1), np.uint8))
    cv2.imwrite(str(thin), np.zeros((2, 4000), np.uint8))
    # a blank image of another size is a rejected view too, not "views have different image sizes"
    cv2.imwrite(str(small_blank), np.full((240, 320), 120, np.uint8))
    out = tmp_path / "cam.yaml"
    assert _intrinsics(boards, tiny, thin, small_blank, out=out, extra=["--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    reasons = {r["view"]: r["reason"] for r in res["views_rejected"]}
    assert set(reasons) == {str(tiny), str(thin), str(small_blank)}
    assert "too small" in reasons[str(tiny)] and "1x1" in reasons[str(tiny)]
    assert "too small" in reasons[str(thin)] and "4000x2" in reasons[str(thin)]
    assert len(res["views_used"]) == 6 and out.exists()


def test_detect_chessboard_on_images_too_small_for_the_board():
    board = cal.Chessboard(9, 6, 0.025)
    for shape in [(1, 1), (2, 4000), (14, 640), (0, 0)]:
        det = cal.detect_chessboard(np.zeros(shape, np.uint8), board)
        assert not det.found and "too small" in det.reason
    # big enough to search: an ordinary "not found"
    det = cal.detect_chessboard(np.full((40, 60), 100, np.uint8), board)
    assert not det.found and "no 9x6 chessboard" in det.reason


def test_board_size_upper_bound(boards, tmp_path, capsys):
    with pytest.raises(InvalidParameter, match="at most 100"):
        cal.parse_board("99999999999x6")
    with pytest.raises(InvalidParameter, match="cols"):
        cal.Chessboard(101, 6, 0.025)
    assert cal.Chessboard(100, 100, 0.01).n_corners == 10000
    rc = cli.main(
        [
            "calibrate",
            "intrinsics",
            str(boards),
            "--board",
            "99999999999x6",
            "--square",
            "0.025",
            "--out",
            str(tmp_path / "c.yaml"),
        ]
    )
    assert rc == 2
    _one_error_line(capsys, "--board", "at most 100")
    assert not (tmp_path / "c.yaml").exists()


def test_square_size_bounds(boards, tmp_path, capsys):
    for bad in ("1e300", "1e-300", "nan", "inf"):
        rc = cli.main(
            [
                "calibrate",
                "intrinsics",
                str(boards),
                "--board",
                "9x6",
                "--square",
                bad,
                "--out",
                str(tmp_path / "c.yaml"),
            ]
        )
        assert rc == 2
        _one_error_line(capsys, "--square")
    with pytest.raises(InvalidParameter, match="square"):
        cal.Chessboard(9, 6, 25.0)  # millimetres by mistake


# ---------------------------------------------------------------------- 2. output paths
def test_intrinsics_out_that_cannot_be_a_file(boards, tmp_path, capsys):
    before = sorted(p.name for p in boards.iterdir())
    assert _intrinsics(boards, out=boards) == 2
    _one_error_line(capsys, "folder", str(boards))
    assert sorted(p.name for p in boards.iterdir()) == before
    text = tmp_path / "text.txt"
    text.write_text("keep me\n")
    assert _intrinsics(boards, out=text / "cam.yaml") == 2
    _one_error_line(capsys, "text.txt", "is a file")
    assert text.read_text() == "keep me\n"
    # a trailing slash names a folder: refused, and nothing is created
    assert _intrinsics(boards, out=f"{tmp_path / 'newdir'}/") == 2
    _one_error_line(capsys, "folder")
    assert not (tmp_path / "newdir").exists()


def test_extrinsic_out_that_cannot_be_a_file(lidar_session, tmp_path, capsys):
    cam, images, clouds = lidar_session
    assert _extrinsic(cam, images, clouds, tmp_path) == 2
    _one_error_line(capsys, "folder")
    text = tmp_path / "text.txt"
    text.write_text("")
    assert _extrinsic(cam, images, clouds, text / "T.yaml") == 2
    _one_error_line(capsys, "is a file")


def test_synth_out_that_cannot_be_a_folder(tmp_path, capsys):
    text = tmp_path / "text.txt"
    text.write_text("keep me\n")
    for out in (text, text / "sub"):
        assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "2"]) == 2
        _one_error_line(capsys, "text.txt", "is a file")
    assert text.read_text() == "keep me\n"
    # a folder where truth.json goes: refused before any image is written
    out = tmp_path / "boards"
    (out / "truth.json").mkdir(parents=True)
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "2"]) == 2
    _one_error_line(capsys, "truth.json", "folder")
    assert sorted(p.name for p in out.iterdir()) == ["truth.json"]


def test_synth_that_fails_leaves_no_folder(tmp_path, capsys):
    small = tmp_path / "small.yaml"
    calib_io.write_camera(small, CameraModel(np.array([[10.0, 0, 5], [0, 10, 5], [0, 0, 1]]), [], (10, 10)))
    out = tmp_path / "never"
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "2", "--camera", str(small)]) == 2
    _one_error_line(capsys, "board poses")
    assert not out.exists()
    # a mistyped image size would exhaust memory when rendering: refused up front
    huge = tmp_path / "huge.yaml"
    calib_io.write_camera(huge, CameraModel(np.array([[5e4, 0, 5e4], [0, 5e4, 5e4], [0, 0, 1]]), [], (100000, 100000)))
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "1", "--camera", str(huge)]) == 2
    _one_error_line(capsys, "too large to render")
    assert not out.exists()
    # every view is held in memory before writing: the number of views is bounded
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "1001"]) == 2
    _one_error_line(capsys, "--n", "1000")
    assert not out.exists()


# ---------------------------------------------------------------------- 3. clouds: NaN points, strings
def test_fit_plane_mask_matches_the_input_with_nan_points():
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-1, 1, (100, 2)), np.full(100, 2.0)])
    P[[3, 50]] = np.nan
    P[7, 1] = np.inf
    n, d, inl = cal.fit_plane(P)
    assert inl.shape == (100,) and not inl[[3, 7, 50]].any()
    assert P[inl].shape == (97, 3) and d == pytest.approx(2.0)
    # select_board_points indexes its points with the mask
    sel = lidar.select_board_points(P, center=[0, 0, 2.0], radius=3.0)
    assert len(sel) == 97 and np.isfinite(sel).all()


def test_extrinsic_drops_and_counts_non_finite_points(lidar_session, tmp_path, capsys):
    cam, images, clouds = lidar_session
    P = np.load(clouds[0])
    P[3] = np.nan
    P[5, 1] = np.inf
    nan_cloud = tmp_path / "nan.npy"
    np.save(nan_cloud, P)
    out = tmp_path / "T.yaml"
    assert _extrinsic(cam, images, [str(nan_cloud), *clouds[1:]], out, ["--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n_nonfinite_dropped"] == [2, 0, 0, 0, 0, 0, 0, 0] and out.exists()
    assert _extrinsic(cam, images, [str(nan_cloud), *clouds[1:]], out, ["--force"]) == 0
    assert f"dropped 2 NaN or infinite points from {nan_cloud}" in capsys.readouterr().out
    # a cloud with no finite point at all: named in the error
    allnan = tmp_path / "allnan.npy"
    np.save(allnan, np.full((50, 3), np.nan))
    assert _extrinsic(cam, images, [str(allnan), *clouds[1:]], tmp_path / "T2.yaml") == 2
    _one_error_line(capsys, "allnan.npy", "finite")
    assert not (tmp_path / "T2.yaml").exists()


def test_extrinsic_refuses_a_cloud_of_strings(lidar_session, tmp_path, capsys):
    cam, images, clouds = lidar_session
    bad = tmp_path / "strings.npy"
    np.save(bad, np.array([["a", "b", "c"]] * 20))
    assert _extrinsic(cam, images, [str(bad), *clouds[1:]], tmp_path / "T.yaml") == 2
    _one_error_line(capsys, "strings.npy", "dtype <U1")
    assert not (tmp_path / "T.yaml").exists()


def _npy_header(shape) -> bytes:
    """The header of a float64 .npy of ``shape`` (its data left to the caller)."""
    import struct

    hdr = f"{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}"
    hdr = hdr + " " * (118 - len(hdr)) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode()


@pytest.mark.parametrize(
    "name, make, words",
    [
        ("empty.npy", lambda p: p.write_bytes(b""), ["cannot read"]),
        ("complex.npy", lambda p: np.save(p, np.ones((20, 3)) * 1j), ["dtype complex128"]),
        ("archive.npy", lambda p: p.write_bytes(_npz_bytes()), [".npz archive"]),
        ("empty.txt", lambda p: p.write_text(""), ["no points"]),
        ("words.txt", lambda p: p.write_text("a b c\nd e f\n"), ["cannot read"]),  # a header, then words
        ("junk.pcd", lambda p: p.write_text("garbage\n"), ["expected a PCD header"]),
        ("junk.ply", lambda p: p.write_text("garbage\n"), ["expected a PLY header"]),
        ("cut.ply", lambda p: p.write_text(_PLY_HEAD + "1 2 3\n"), ["not a readable PLY file"]),
        ("folder.npy", lambda p: p.mkdir(), ["is a folder"]),
        # headers that declare far more than the file holds: refused, not allocated (a MemoryError)
        ("huge.npy", lambda p: p.write_bytes(_npy_header((10**12, 3)) + b"\0" * 48), ["cannot read"]),
        ("huge.ply", lambda p: p.write_text(_PLY_HEAD.replace("element vertex 10", "element vertex 999999999999")
                                            + "1 2 3\n"), ["999999999999 vertex rows"]),
        ("huge.pcd", lambda p: p.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                                            "COUNT 99999999999 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n"),
         ["COUNT 99999999999"]),
    ],
)
def test_load_points_bad_files(tmp_path, capfd, name, make, words):
    p = tmp_path / name
    make(p)
    with pytest.raises(FileFormatError) as exc:
        cal.load_points(p)
    assert name in str(exc.value)
    for w in words:
        assert w in str(exc.value)
    # nothing else reaches the terminal (open3d / RPly warnings, numpy's UserWarning)
    cap = capfd.readouterr()
    assert cap.out == "" and cap.err == ""


_PLY_HEAD = (
    "ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
)


def _npz_bytes() -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, a=np.zeros((20, 3)))
    return buf.getvalue()


def test_calibrate_extrinsic_library_names_the_view():
    pts = [np.zeros((5, 3))] * 3
    planes = [(np.array([0.0, 0.0, 1.0]), 1.0)] * 3
    with pytest.raises(CalibrationError, match=r"view 0 \(a\.npy\)"):
        cal.calibrate_extrinsic(planes, pts, names=["a.npy", "b.npy", "c.npy"])
    with pytest.raises(InvalidParameter, match="numbers"):
        cal.calibrate_extrinsic(planes, [np.array([["a", "b", "c"]] * 20)] * 3)


# ---------------------------------------------------------------------- 4. numeric options
@pytest.mark.parametrize(
    "argv, option",
    [
        (
            ["intrinsics", "x.png", "--board", "9x6", "--square", "0.025", "--out", "o.yaml", "--max-view-rms", "nan"],
            "--max-view-rms",
        ),
        (
            ["intrinsics", "x.png", "--board", "9x6", "--square", "0.025", "--out", "o.yaml", "--max-view-rms", "0"],
            "--max-view-rms",
        ),
        (
            ["intrinsics", "x.png", "--board", "9x6", "--square", "0.025", "--out", "o.yaml", "--outlier-factor", "-1"],
            "--outlier-factor",
        ),
        (
            [
                "intrinsics",
                "x.png",
                "--board",
                "9x6",
                "--square",
                "0.025",
                "--out",
                "o.yaml",
                "--outlier-factor",
                "nan",
            ],
            "--outlier-factor",
        ),
        (
            ["intrinsics", "x.png", "--board", "9x6", "--square", "0.025", "--out", "o.yaml", "--min-views", "0"],
            "--min-views",
        ),
        (
            ["intrinsics", "x.png", "--board", "9x6", "--square", "0.025", "--out", "o.yaml", "--min-views", "2.5"],
            "--min-views",
        ),
        (["synth", "--out", "d", "--seed", "-1"], "--seed"),
        (["synth", "--out", "d", "--seed", "1.5"], "--seed"),
        (["synth", "--out", "d", "--n", "0"], "--n"),
        (["synth", "--out", "d", "--n", "many"], "--n"),
    ],
)
def test_numeric_options_are_usage_errors(tmp_path, monkeypatch, capsys, argv, option):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        cli.main(["calibrate", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}:" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_outlier_factor_zero_still_turns_the_check_off(boards, tmp_path, capsys):
    assert _intrinsics(boards, out=tmp_path / "c.yaml", extra=["--outlier-factor", "0", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["views_used"]) == 6


def test_calibrate_intrinsics_library_refuses_nan_options():
    dets = [cal.BoardDetection("v", None, (640, 480), "no board")]
    board = cal.Chessboard()
    for kw in (
        {"max_view_rms_px": float("nan")},
        {"outlier_factor": -1.0},
        {"outlier_factor": float("nan")},
        {"min_views": 0},
    ):
        with pytest.raises(InvalidParameter, match=next(iter(kw))):
            cal.calibrate_intrinsics(dets, board, **kw)
    # outlier_factor 0 is an option (every view above min_outlier_px is an outlier): the run gets as
    # far as the views, here none with a board
    with pytest.raises(CalibrationError):
        cal.calibrate_intrinsics(dets, board, outlier_factor=0.0)


# ---------------------------------------------------------------------- 5. other bad files
def test_extrinsic_unreadable_image_is_a_rejected_view(lidar_session, tmp_path, capsys):
    cam, images, clouds = lidar_session
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    assert _extrinsic(cam, [str(junk), *images[1:]], clouds, tmp_path / "T.yaml", ["--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["views_rejected"][0]["view"] == str(junk) and "not an image" in res["views_rejected"][0]["reason"]
    assert len(res["views_used"]) == 7


def test_extrinsic_missing_cloud_is_reported_even_for_a_rejected_view(lidar_session, tmp_path, capsys):
    cam, images, clouds = lidar_session
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    missing = str(tmp_path / "missing.npy")
    assert _extrinsic(cam, [str(junk), *images[1:]], [missing, *clouds[1:]], tmp_path / "T.yaml") == 2
    _one_error_line(capsys, "missing.npy", "does not exist")
    with pytest.raises(DataNotFound):
        cal.load_points(missing)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[" * 5000 + "]" * 5000, ["nested too deeply"]),
        (
            "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n"
            "  rows: 1e300\n  cols: 3\n  data: [1]\n",
            ["camera_matrix", "far too large"],
        ),
    ],
)
def test_camera_file_that_breaks_the_reader(lidar_session, tmp_path, capsys, text, words):
    cam, images, clouds = lidar_session
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(FileFormatError):
        calib_io.read_camera(bad)
    assert _extrinsic(bad, images, clouds, tmp_path / "T.yaml") == 2
    line = _one_error_line(capsys, "bad.yaml", *words)
    assert len(line) < 300


def test_console_script_tiny_image_and_nan_cloud(lidar_session, tmp_path):
    """The audit's two tracebacks, through the installed entry point."""
    cam, images, clouds = lidar_session
    P = np.load(clouds[0])
    P[0] = np.nan
    nan_cloud = tmp_path / "nan.npy"
    np.save(nan_cloud, P)
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1), np.uint8))
    base = [sys.executable, "-m", "leafkit", "calibrate"]
    env_run = dict(capture_output=True, text=True, timeout=300)
    proc = subprocess.run(
        base
        + ["extrinsic", "--camera", str(cam), "--images", *images, "--clouds", str(nan_cloud), *clouds[1:]]
        + ["--board", "7x5", "--square", "0.1", "--out", str(tmp_path / "T.yaml")],
        **env_run,
    )
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    proc = subprocess.run(
        base
        + ["intrinsics", str(tiny), "--board", "99999999999x6", "--square", "0.025", "--out", str(tmp_path / "c.yaml")],
        **env_run,
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "--board" in proc.stderr


def test_synth_that_fails_while_writing_keeps_the_previous_views(tmp_path, monkeypatch, capsys):
    out = tmp_path / "views"
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "3", "--seed", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real = cv2.imwrite
    calls = []

    def full_disk(path, img, *a):
        calls.append(path)
        return False if len(calls) == 2 else real(path, img, *a)

    monkeypatch.setattr(cv2, "imwrite", full_disk)
    capsys.readouterr()
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "3", "--seed", "2"]) == 2
    assert "OpenCV could not write the image" in capsys.readouterr().err
    assert len(calls) == 2  # it stopped at the failed view
    # every old view and its truth as they were, nothing new and no temporary folder beside them
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# ---------------------------------------------------------------------- a user's own image sets
def test_existing_out_is_kept_unless_force(boards, lidar_session, tmp_path, capsys):
    out = tmp_path / "cam.yaml"
    out.write_text("an earlier calibration\n")
    assert _intrinsics(boards, out=out) == 2
    _one_error_line(capsys, str(out), "already exists", "--force")
    assert out.read_text() == "an earlier calibration\n"
    assert _intrinsics(boards, out=out, extra=["--force"]) == 0
    assert calib_io.read_camera(out).size == (640, 480)
    cam, images, clouds = lidar_session
    T = tmp_path / "T.yaml"
    T.write_text("keep\n")
    assert _extrinsic(cam, images, clouds, T) == 2
    _one_error_line(capsys, str(T), "already exists")
    assert T.read_text() == "keep\n"
    assert _extrinsic(cam, images, clouds, T, ["--force"]) == 0
    assert calib_io.read_transform(T, "T_sensor_to_camera").shape == (4, 4)


def test_an_image_named_twice_is_one_view(boards, tmp_path, capsys):
    first = sorted(boards.glob("board_*.png"))[0]
    out = tmp_path / "cam.yaml"
    assert _intrinsics(boards, first, boards / ".." / boards.name / first.name, out=out, extra=["--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert len(res["views_used"]) == 6 and res["views_rejected"] == []
    assert int(cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ).getNode("nframes").real()) == 6


def test_text_output_lists_each_views_error_worst_first(boards, tmp_path, capsys):
    assert _intrinsics(boards, out=tmp_path / "cam.yaml", extra=["--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["std_px"]) == {"fx", "fy", "cx", "cy"} and res["warnings"] == []
    assert _intrinsics(boards, out=tmp_path / "cam2.yaml") == 0
    text = capsys.readouterr().out
    lines = [ln for ln in text.splitlines() if ln.startswith("view ")]
    assert len(lines) == 6
    for ln in lines:
        name, e = ln[len("view "):].rsplit(": RMS ", 1)
        assert float(e.split()[0]) == pytest.approx(res["per_view_rms_px"][name], abs=1e-4)
    errs = [float(ln.rsplit(": RMS ", 1)[1].split()[0]) for ln in lines]
    assert errs == sorted(errs, reverse=True)
    assert "std fx" in text


def test_unreadable_image_is_reported_once_not_by_opencv(boards, tmp_path, capfd):
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
    assert _intrinsics(boards, broken, out=tmp_path / "cam.yaml", extra=["--json"]) == 0
    cap = capfd.readouterr()
    res = json.loads(cap.out)
    assert {r["view"] for r in res["views_rejected"]} == {str(broken)}
    assert "IHDR" not in cap.err and "[ERROR" not in cap.err, cap.err


def test_views_of_different_sizes_are_named(boards, tmp_path, capsys):
    first = sorted(boards.glob("board_*.png"))[0]
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), cv2.resize(cv2.imread(str(first)), (800, 600)))
    out = tmp_path / "cam.yaml"
    assert _intrinsics(boards, big, out=out) == 2
    line = _one_error_line(capsys, "different image sizes", "800x600: 1", str(big), "640x480: 6")
    assert line.index("640x480") < line.index("800x600")  # the common size first
    assert not out.exists()


def test_board_found_nowhere_explains_the_corner_count(boards, tmp_path, capsys):
    assert cli.main(["calibrate", "intrinsics", str(boards), "--board", "10x7", "--square", "0.025",
                     "--out", str(tmp_path / "c.yaml")]) == 2
    _one_error_line(capsys, "not found in any of the 6 views", "inner corners", "11x8 squares has 10x7")


def test_synth_keeps_ones_own_board_photos_and_truth(tmp_path, capsys):
    out = tmp_path / "boards"
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "3", "--seed", "1"]) == 0
    assert cli.main(["calibrate", "synth", "--out", str(out), "--n", "2", "--seed", "2"]) == 0  # an earlier set: replaced
    assert json.loads((out / "truth.json").read_text())["seed"] == 2
    assert sorted(p.name for p in out.iterdir()) == ["board_000.png", "board_001.png", "truth.json"]
    capsys.readouterr()
    # real photographs named like the views, and a truth.json of one's own: refused, nothing changed
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "board_000.png").write_bytes(b"my photo")
    assert cli.main(["calibrate", "synth", "--out", str(mine), "--n", "2"]) == 2
    _one_error_line(capsys, "board_000.png", "another folder")
    (mine / "truth.json").write_text('{"mine": true}')
    (mine / "board_000.png").rename(mine / "board_009.png")  # beyond --n 2: not written, but truth.json is
    assert cli.main(["calibrate", "synth", "--out", str(mine), "--n", "2"]) == 2
    _one_error_line(capsys, "truth.json")
    assert (mine / "truth.json").read_text() == '{"mine": true}' and (mine / "board_009.png").read_bytes() == b"my photo"
    assert sorted(p.name for p in mine.iterdir()) == ["board_009.png", "truth.json"]
