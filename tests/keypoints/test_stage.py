"""DetectKeypoints (stage folder in, keypoints.json + keypoints.png out), stage II's choice between a
--keypoints file and the detected keypoints, the keypoint start, and where both stages sit in the DAG."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from keypoint_helpers import raycast_views, two_colour_sphere
from PIL import Image

from pipeline.config import load_config
from pipeline.geometry.cameras import view_grid
from pipeline.stages import STAGES, keys_for
from pipeline.stages.keypoints import STAGE, read_keypoints
from pipeline.stages.optimize import keypoint_curves, stage_keypoints
from pipeline.stages.registry import StageContext

CENTER, SCALE = [1.0, 2.0, 3.0], 2.0


def _render_folder(rt, V, F, uv, tex, cams):
    """A render_train folder of ray-cast surface renders and depth maps of the mesh (V, F) with texture ``tex``."""
    rgb, depth = raycast_views(V, F, uv, tex, cams)
    (rt / "surface").mkdir(parents=True)
    (rt / "depth").mkdir()
    (rt / "cameras.json").write_text(json.dumps({"cameras": [c.to_dict() for c in cams]}))
    for i in range(len(cams)):
        Image.fromarray((rgb[i].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)).save(rt / "surface" / f"{i:04d}.png")
        np.save(rt / "depth" / f"{i:04d}.npy", depth[i].numpy())
    return rt


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("kp-stage")
    V, F, uv, tex, region = two_colour_sphere()
    clean = root / "clean"
    clean.mkdir()
    np.savez(clean / "mesh.npz", vertices=V, faces=F, uv=uv)
    (clean / "mesh_meta.json").write_text(json.dumps({"normalization": {"center": CENTER, "scale": SCALE}}))
    Image.fromarray((tex * 255).astype(np.uint8)).save(clean / "texture.png")
    cams = view_grid(2, 6, (0.0, 40.0), 2.2, 60.0, 64)
    rt = _render_folder(root / "render_train", V, F, uv, tex, cams)
    mesh = root / "sphere.obj"
    mesh.write_text("".join(f"v {x * SCALE + CENTER[0]} {y * SCALE + CENTER[1]} {z * SCALE + CENTER[2]}\n" for x, y, z in V))
    return {"clean": clean, "render_train": rt}, V, region, mesh


def _run(tmp_path, inputs, **over):
    cfg = load_config("smoke", {"run.device": "cpu", "keypoints.count": 2, **over})
    out = tmp_path / "keypoints"
    out.mkdir()
    STAGE.run(StageContext(cfg=cfg, out=out, inputs=inputs))
    return out, cfg


def test_detect_keypoints_without_clip_uses_geometric_features(tmp_path, folders):
    inputs, V, region, _ = folders
    out, _ = _run(tmp_path, inputs, **{"keypoints.geometric_weights": [1.0, 1.0, 2.0, 1.0, 1.0]})
    doc = read_keypoints(out)
    assert doc["source"] == "detected" and doc["count"] == 2
    assert doc["feature_kind"] == "geometric (normal, curvature, colour, position)"
    ids = doc["vertex_ids"]
    assert sorted(region[ids].tolist()) == [False, True]  # one keypoint on each colour region
    assert np.allclose(doc["normalized"], V[ids]) and np.allclose(doc["points"], V[ids] * SCALE + np.array(CENTER))
    assert sum(doc["cluster_sizes"]) == doc["seen_vertices"] <= doc["vertices"] == len(V)
    assert (out / "keypoints.png").is_file() and doc["device"] == "cpu"


@pytest.mark.slow
def test_detect_keypoints_with_clip_random_back_projects_clip_features(tmp_path, folders):
    inputs, *_ = folders
    out, _ = _run(tmp_path, inputs, **{"run.encoder": "clip-random", "keypoints.clip_model": "RN50",
                                       "keypoints.max_views": 4, "keypoints.kmeans_restarts": 2})
    doc = read_keypoints(out)
    assert doc["feature_kind"] == "clip-random RN50 layer3" and doc["feature_dim"] == 1024 and doc["pca_dim"] == 64
    assert doc["count"] == 2 and len(set(doc["vertex_ids"])) == 2


def test_stage2_takes_the_file_over_the_detected_keypoints(tmp_path, folders):
    inputs, V, region, mesh = folders
    det, cfg = _run(tmp_path, inputs)
    meta = {"normalization": {"center": CENTER, "scale": SCALE}}
    out = tmp_path / "s2"
    out.mkdir()
    ctx = StageContext(cfg=cfg, out=out, inputs={**inputs, "keypoints": det})
    kp, doc = stage_keypoints(ctx, meta)
    assert doc["source"] == "detected" and torch.allclose(kp, torch.tensor(V[doc["vertex_ids"]], dtype=torch.float32))
    assert (out / "keypoints.json").read_text() == (det / "keypoints.json").read_text() and (out / "keypoints.png").is_file()
    f = tmp_path / "mine.json"
    f.write_text(json.dumps({"vertices": [0, 5, 7]}))
    out2 = tmp_path / "s2b"
    out2.mkdir()
    ctx = StageContext(cfg=cfg, out=out2, inputs={**inputs, "keypoints": det}, keypoints=str(f), mesh=str(mesh))
    kp, doc = stage_keypoints(ctx, meta)
    assert doc["source"] == "file" and doc["count"] == 3
    assert torch.allclose(kp, torch.tensor(V[[0, 5, 7]], dtype=torch.float32), atol=1e-5)
    written = json.loads((out2 / "keypoints.json").read_text())
    assert written["source"] == "file" and np.allclose(written["points"], V[[0, 5, 7]] * SCALE + np.array(CENTER))
    assert (out2 / "keypoints.png").is_file()
    out3 = tmp_path / "s2c"
    out3.mkdir()
    assert stage_keypoints(StageContext(cfg=cfg, out=out3, inputs=inputs), meta) == (None, {"source": "none"})


def test_keypoint_start_is_the_authors_three_curves_per_keypoint():
    kp = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.1, -0.2]])
    curves, note = keypoint_curves(kp, 3, 0.04, seed=1)
    assert curves.shape == (6, 4, 3) and note == {"keypoints": 2, "per_keypoint": 3}
    assert torch.equal(curves[:, 0], kp.repeat_interleave(3, dim=0))
    steps = (curves[:, 1:] - curves[:, :-1]).reshape(-1, 3)
    assert 0.02 < float(steps.std()) < 0.06  # the sigma = 0.04 walk
    assert torch.equal(curves, keypoint_curves(kp, 3, 0.04, seed=1)[0])


def test_fit_sdf_and_detect_keypoints_sit_upstream_of_stage2():
    cfg = load_config("cpu", {"sdf.backend": "neural"})
    assert {"sdf", "keypoints"} <= set(STAGES["stage2"].input_names(cfg)) and "sdf" in STAGES["stage1"].input_names(cfg)
    exact = load_config("cpu")  # auto on a CPU: the exact distance, no FitSDF in the graph
    assert "sdf" not in STAGES["stage1"].input_names(exact) + STAGES["stage2"].input_names(exact)
    assert "keypoints" not in STAGES["stage2"].input_names(load_config("3doodle"))  # no localized loss, no init
    assert "sdf" not in STAGES["stage2"].input_names(load_config("no_sdf"))
    ext = {"mesh": "m" * 16, "keypoints": "", "encoder_stage1": "lines", "encoder_stage2": "lines"}
    after = {"stage1", "stage2", "select", "polish", "strokes", "eval"}

    def changed(over, ext2=None, base=cfg):
        a, b = keys_for(base, ext), keys_for(load_config("cpu", {**base_over(base), **over}), ext2 or ext)
        return {n for n in a if a[n] != b.get(n)}

    def base_over(base):
        return {"sdf.backend": base.sdf.backend}

    assert changed({"sdf.steps": 10}) == {"sdf"} | after
    assert changed({"sdf.steps": 10}, base=exact) == set()  # nothing fits the SDF, nothing reruns
    assert changed({"sdf.backend": "auto"}) == {"sdf"} | after  # sdf: no longer in the graph
    assert changed({"keypoints.count": 5}) == {"keypoints"} | after - {"stage1"}
    assert changed({"render.device": "cpu"}) == set() and changed({"run.device": "cpu"}) == set()
    assert changed({}, dict(ext, device="cuda")) == {"sdf", "keypoints"} | after
    assert changed({}, dict(ext, encoder_keypoints="clip")) == {"keypoints"} | after - {"stage1"}


def test_keypoints_on_the_work_copy_are_full_mesh_vertices(tmp_path):
    """A scan above ``mesh.work_faces``: the keypoints are found on the work copy, then moved to full-mesh vertices."""
    import open3d as o3d

    from pipeline.geometry.distance import raycasting_scene
    from pipeline.mesh.clean import clean_mesh, write_clean_mesh

    V0, F0, *_ = two_colour_sphere(subdivisions=4)  # 5120 faces
    mesh = tmp_path / "sphere.obj"
    mesh.write_text("".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in V0)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F0))
    r = clean_mesh(mesh, decimate_above=10 ** 9, remove_interior=False, work_faces=2000, work_target=800)
    clean = tmp_path / "clean"
    write_clean_mesh(r, clean)
    cams = view_grid(2, 4, (0.0, 40.0), 2.2, 60.0, 48)
    rt = _render_folder(tmp_path / "render_train", r.vertices, r.faces, np.zeros((len(r.vertices), 2)),
                        np.full((4, 4, 3), 0.7), cams)
    out = tmp_path / "keypoints"
    out.mkdir()
    cfg = load_config("smoke", {"run.device": "cpu", "keypoints.count": 6, "keypoints.kmeans_restarts": 2})
    STAGE.run(StageContext(cfg=cfg, out=out, inputs={"clean": clean, "render_train": rt}))
    doc = read_keypoints(out)
    assert doc["count"] == 6 and doc["vertices"] == len(r.vertices) and doc["work_vertices"] == len(r.work_vertices)
    kp = np.asarray(doc["normalized"])
    assert np.array_equal(kp, r.vertices[doc["vertex_ids"]])  # full-mesh vertices ...

    def dist(V, F):
        return raycasting_scene(V, F).compute_distance(o3d.core.Tensor(kp.astype(np.float32))).numpy().max()

    assert dist(r.vertices, r.faces) < 1e-5  # ... hence on the full surface, and next to the work copy's
    assert dist(r.work_vertices, r.work_triangles) < 0.02
