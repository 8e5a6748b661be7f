"""From fusion to the punch: ``leafkit device run --targets`` reads what ``leafkit fuse --json`` printed."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from leafkit.cli import main
from leafkit.device.run import Target, targets_from_fusion
from leafkit.errors import InvalidParameter


def _leaf(angles, sizes, best, status="ok", with_best_angle=True):
    grasp = [[0.01 * i, -0.1, 0.5 + 0.01 * i] for i in range(len(angles))]
    d = {"box": [0, 0, 10, 10], "status": status, "reason": "" if status == "ok" else "no points in the box",
         "angles_deg": angles, "weights": [1 / len(angles)] * len(angles) if angles else [],
         "grasp_points": grasp, "best_grasp_point": grasp[best] if status == "ok" else None,
         "cluster_sizes": sizes, "best": best if status == "ok" else -1}
    if with_best_angle:
        d["best_angle_deg"] = angles[best] if status == "ok" else None
    return d


def test_fusion_frames_give_each_ok_leaf_its_best_component_in_order():
    frames = [{"frame": "a.png", "leaves": [_leaf([20.0, 68.0], [40, 90], 1), _leaf([], [], -1, status="empty")]},
              {"frame": "b.png", "leaves": [_leaf([12.0, 30.0, 50.0], [300, 20, 10], 0)]}]
    targets, skipped = targets_from_fusion(frames)
    assert skipped == 1
    assert [t.leaf_angle_deg for t in targets] == [68.0, 12.0]  # the biggest cluster's component, not the first
    assert targets[0].grasp == pytest.approx((0.01, -0.1, 0.51)) and targets[1].grasp == pytest.approx((0.0, -0.1, 0.5))
    # one frame object (what a single `leafkit fuse --json` prints) reads like a list of one
    one, skipped1 = targets_from_fusion(frames[1])
    assert one == targets[1:] and skipped1 == 0


def test_a_file_without_best_angle_takes_the_angle_of_the_best_grasp_point():
    leaf = _leaf([20.0, 68.0, 80.0], [40, 90, 5], 1, with_best_angle=False)
    [t], _ = targets_from_fusion({"leaves": [leaf]})
    assert t.leaf_angle_deg == 68.0 and t.grasp == tuple(leaf["grasp_points"][1])


def test_plain_target_lists_still_read_and_bad_items_are_named():
    targets, skipped = targets_from_fusion([{"leaf_angle_deg": 36, "grasp": [0, 0.1, 0.4]}, {}, {"grasp": None}])
    assert skipped == 0 and targets[0] == Target(36.0, (0.0, 0.1, 0.4)) and targets[1] == Target() == targets[2]
    for doc, needle in [([{"leaf_angle": 3}], "item 0 has unknown key(s) leaf_angle"),
                        ([{"leaf_angle_deg": 200}], "item 0: leaf angle (degrees) must be a number in [0, 180]"),
                        ([{}, {"leaf_angle_deg": "12"}], "item 1: leaf angle"),
                        ([{"grasp": [0, 1]}], "grasp point must be [x, y, z]"),
                        ([{"grasp": [0, float("nan"), 1]}], "grasp point must be [x, y, z]"),
                        ([{"grasp": [120, -40, 650]}], "in metres, each within 10 m"),  # millimetres
                        ([3], "item 0 is int, not an object"),
                        ({"leaves": 3}, "'leaves' must be a list of objects"),
                        ("x", "expected a JSON list or a fusion result object")]:
        with pytest.raises(ValueError, match=None) as ei:
            targets_from_fusion(doc)
        assert needle in str(ei.value), (doc, str(ei.value))
    with pytest.raises(InvalidParameter, match=r"grasp point"):
        Target(grasp="abc")
    with pytest.raises(InvalidParameter, match=r"leaf angle"):
        Target(leaf_angle_deg=True)


def test_estimate_object_and_its_dict_agree():
    from leafkit.fusion.pipeline import LeafEstimate

    est = LeafEstimate(status="ok", angles_deg=np.array([10.0, 49.7, 68.0]), weights=np.array([0.1, 0.49, 0.41]),
                       grasp_points=np.array([[0, 0, 0.4], [0, 0.1, 0.5], [0.1, 0.1, 0.6]]),
                       cluster_sizes=np.array([5, 200, 900]), best=2, best_grasp_point=np.array([0.1, 0.1, 0.6]))
    assert est.best_angle_deg == 68.0 and est.to_dict()["best"] == 2 and est.to_dict()["best_angle_deg"] == 68.0
    assert Target.from_estimate(est) == Target.from_estimate(est.to_dict()) == Target(68.0, (0.1, 0.1, 0.6))
    empty = LeafEstimate(status="empty", reason="no points")
    assert np.isnan(empty.best_angle_deg) and empty.to_dict()["best_angle_deg"] is None
    assert Target.from_estimate(empty) == Target()


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    """A synthetic frame in the dataset layout and what `leafkit fuse --json` prints for its truth boxes."""
    synth = pytest.importorskip("leafkit.synth")
    from leafkit.io.dataset import write_frame

    root = tmp_path_factory.mktemp("frame")
    for seed in range(9201, 9231):
        f = synth.render_frame(seed)
        if len(f.boxes()) >= 2:
            break
    write_frame(root, "test", "f0", f.rgb, f.depth_mm, f.boxes(), truth=f.truth)
    return root


def test_fuse_json_drives_the_samples_it_names(fused, tmp_path, capsys):
    frame = fused / "images" / "test" / "f0.png"
    assert main(["fuse", str(frame), "--boxes", "truth", "--json"]) == 0
    out = capsys.readouterr().out
    doc = json.loads(out)
    ok = [lf for lf in doc["leaves"] if lf["status"] == "ok"]
    assert len(ok) >= 2
    for lf in ok:  # the angle logged is the component whose grasp cluster is biggest, whatever its weight
        assert lf["cluster_sizes"][lf["best"]] == max(lf["cluster_sizes"])
        assert lf["best_angle_deg"] == lf["angles_deg"][lf["best"]]
        assert lf["best_grasp_point"] == lf["grasp_points"][lf["best"]]
    path = tmp_path / "fused.json"
    path.write_text(out)

    log = tmp_path / "samples.sqlite"
    n = len(ok) + 1
    assert main(["device", "run", "--port", f"sim://?state={tmp_path / 'dev.json'}", "--log", str(log),
                 "--samples", str(n), "--targets", str(path), "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["exit"] == 0
    assert f"{len(ok)} target(s) for {n} samples: the last 1 are logged without a leaf angle" in cap.err
    assert main(["samples", "export", "--log", str(log), "--csv", str(tmp_path / "labels.csv")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "labels.csv", newline="")))
    assert [int(r["hole"]) for r in rows] == list(range(1, n + 1))
    for r, lf in zip(rows, ok):
        assert float(r["leaf_angle_deg"]) == pytest.approx(lf["best_angle_deg"])
        got = [float(r[k]) for k in ("grasp_x_m", "grasp_y_m", "grasp_z_m")]
        assert got == pytest.approx(lf["best_grasp_point"])
    assert rows[-1]["leaf_angle_deg"] == "" and rows[-1]["grasp_x_m"] == ""


def test_every_leaf_empty_is_refused_before_anything_moves(tmp_path, capsys):
    path = tmp_path / "empty.json"
    path.write_text(json.dumps({"frame": "a.png", "leaves": [_leaf([], [], -1, status="empty")] * 2}))
    state = tmp_path / "dev.json"
    log = tmp_path / "samples.sqlite"
    assert main(["device", "run", "--port", f"sim://?state={state}", "--log", str(log), "--samples", "1",
                 "--targets", str(path)]) == 2
    err = capsys.readouterr().err
    assert "no leaf to sample, all 2 leaf estimate(s) are empty" in err and "Traceback" not in err
    assert not log.exists()  # refused before the log was opened or the device touched
    path.write_text("{not json")
    assert main(["device", "run", "--port", "sim://", "--log", str(log), "--samples", "1", "--targets", str(path)]) == 2
    assert "not JSON" in capsys.readouterr().err


def test_more_targets_than_samples_and_missing_gps_are_said(tmp_path, capsys):
    path = tmp_path / "targets.json"
    path.write_text(json.dumps([{"leaf_angle_deg": 10 + i} for i in range(5)]))
    log = tmp_path / "s.sqlite"
    assert main(["device", "run", "--port", f"sim://?state={tmp_path / 'dev.json'}", "--log", str(log),
                 "--samples", "3", "--targets", str(path)]) == 0
    cap = capsys.readouterr()
    assert "5 target(s) in" in cap.err and "--samples 3 takes targets 1-3" in cap.err
    assert "GPS: 0 ok, 0 stale (last fix), 3 without a position (no --gps given)" in cap.out
    assert main(["device", "run", "--port", f"sim://?state={tmp_path / 'dev.json'}", "--log", str(log),
                 "--samples", "2", "--gps", "sim://gps?seed=1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["gps_states"] == {"ok": 2, "stale": 0, "none": 0} and doc["gps_port_failures"] == 0


@pytest.mark.parametrize("doc", [[], {"frame": "a.png", "leaves": []}, [{"frame": "a.png", "leaves": []}]])
def test_a_targets_file_without_leaves_is_refused_before_anything_moves(doc, tmp_path, capsys):
    path = tmp_path / "zero.json"
    path.write_text(json.dumps(doc))
    log = tmp_path / "s.sqlite"
    assert main(["device", "run", "--port", f"sim://?state={tmp_path / 'dev.json'}", "--log", str(log),
                 "--samples", "2", "--targets", str(path)]) == 2
    assert "no leaf to sample (it holds no leaf estimate)" in capsys.readouterr().err
    assert not log.exists() and not (tmp_path / "dev.json").exists()  # no log left, the device never opened
