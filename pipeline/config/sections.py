"""Config sections kept apart so the schema stays small, re-exported by :mod:`pipeline.config.schema`: ``[mesh]``
(CleanMesh) and those of the GPU path, ``[sdf]`` (FitSDF, the neural SDF) and ``[keypoints]`` (DetectKeypoints)."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MeshConfig", "SdfConfig", "KeypointsConfig", "validate_sections"]


@dataclass
class MeshConfig:
    """CleanMesh: repair with pymeshlab, remove hidden interiors, normalise, a decimated copy for rendering (and
    for scans a decimated work copy)."""

    remove_interior: bool = True
    """remove the faces no viewpoint outside the mesh sees (seats inside a CAD car, buried ends of parts)"""
    decimate_above: int = 30000
    """faces; larger meshes get a decimated copy for rendering (the optimisation uses the full mesh)"""
    decimate_target: int = 25000
    """faces of that render copy"""
    work_faces: int = 300000
    """faces; larger meshes (scans) also get a decimated work copy (``work_mesh.npz``): keypoint detection
    and the mesh contours work on it, the render copy is decimated from it; the optimisation's distances and
    the metrics' surface sampling keep the full mesh. Meshes at or below it take exactly the old path"""
    work_target: int = 25000
    """faces of that work copy (vertex clustering to about 2x, then quadric edge collapse): at ``decimate_target``
    it is also the render copy (1.9 M faces: 1.8 s, against 7.5 s for a 100k copy and a render copy from it)"""
    merge_tolerance: float = 1e-6
    """vertices closer than this (relative to the bounding-box diagonal) are merged"""
    up: str = "y"
    """the file's up axis (x, y, z, -x, -y, -z; `--up`): rotated to +Y before normalising, so views orbit it"""
    floater_size: float = 0.01
    """loose pieces (vertices welded by position) whose bounding-box diagonal is below this share of the mesh's are
    removed: a scan's floaters (foam_disc_scan: 49 pieces under 0.4 %), two pixels or less of a training view;
    0 keeps them"""
    ground_share: float = 0.25
    """a plane holding at least this share of the surface (a scan's bench, a floor) and tilted 5-45 degrees from
    the up axis is levelled (:mod:`pipeline.mesh.ground`; foam_disc_scan's bench: 27 %, 24 degrees); 0 never"""


@dataclass
class SdfConfig:
    """FitSDF: the neural SDF Phi (an MLP on Gaussian Fourier features) fitted to open3d distances: signed
    for a mesh closed after welding vertices by position, unsigned for one with boundaries."""

    backend: str = "auto"
    """distance of the adherence term: exact (open3d's distance to the mesh), neural (the fitted Phi, no
    host round trip per step) or auto (exact on the CPU, neural on CUDA)"""
    n_features: int = 256
    """Gaussian Fourier features; the network input is [x, sin(2 pi x B), cos(2 pi x B)] (authors: 256)"""
    feature_scale: float = 5.0
    """standard deviation of the entries of the Fourier matrix B (authors: 5)"""
    hidden: int = 515
    """width of the hidden layers (authors: 515)"""
    layers: int = 3
    """hidden layers with ReLU (authors: 3)"""
    steps: int = 20000
    """Adam steps (authors: 20000)"""
    batch: int = 1024
    """training points per step (authors: 1024)"""
    lr: float = 1e-3
    """initial Adam learning rate (authors: 1e-3); cosine decay to 1 % of it over the steps"""
    train_points: int = 500000
    """pool of training points whose target distances are computed once"""
    near_sigmas: list[float] = field(default_factory=lambda: [0.005, 0.02, 0.08])
    """standard deviations of the Gaussian offsets of surface samples (an equal share of near points each)"""
    uniform_fraction: float = 0.1
    """share of the training points uniform in the cube [-1.1, 1.1]^3"""
    eval_points: int = 10000
    """held-out points of the fit error (mean |Phi - true distance|)"""
    eval_band: float = 0.05
    """the held-out points lie within this distance of the surface"""


@dataclass
class KeypointsConfig:
    """DetectKeypoints (Backto3D, supplement "Keypoint Detection"): per-vertex features (CLIP back-projected
    from the training views, or geometric ones without CLIP), KMeans, the vertex nearest each centre."""

    detect: bool = True
    """detect keypoints for stage II (false: only a --keypoints file gives keypoints)"""
    count: int = 20
    """k, the number of keypoints (supplement: the number of stage-II curves, 20)"""
    clip_model: str = "RN50x16"
    """CLIP model whose spatial feature map is back-projected (supplement: RN50x16)"""
    clip_layer: int = 3
    """activation used as the feature map: 0 stem, 1-4 layer1-layer4 (3: layer3, 24 x 24 at 384^2)"""
    max_views: int = 0
    """training views encoded for the CLIP features, evenly spaced (0 = all)"""
    depth_tol: float = 0.02
    """a vertex is seen in a view when its depth is at most the depth map's plus this (normalised units)"""
    kmeans_restarts: int = 10
    """KMeans runs from k-means++ seeds; the lowest inertia is kept"""
    geometric_weights: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0, 1.0])
    """without CLIP: weights of the feature groups normal, curvature, texture colour, line-evidence
    stability, position (each group scaled to unit variance first)"""
    overlay_views: int = 4
    """training views drawn in keypoints.png"""


def validate_sections(cfg, need) -> None:
    """The checks of run.device, render.device, init "keypoints" and the [sdf] / [keypoints] values;
    ``need(ok, message)`` raises the schema's ConfigError."""
    devs, s, k = ("auto", "cpu", "cuda"), cfg.sdf, cfg.keypoints
    need(0.0 <= cfg.mesh.floater_size < 1.0, f"mesh.floater_size must be in [0, 1), got {cfg.mesh.floater_size}")
    need(cfg.run.device in devs and cfg.render.device in devs, "run.device and render.device must be auto, cpu or cuda")
    need(cfg.stage1.init != "keypoints", "stage1.init cannot be keypoints (keypoints are a stage-II input)")
    need(s.backend in ("auto", "exact", "neural"), f"sdf.backend must be auto, exact or neural, got '{s.backend}'")
    need(min(s.n_features, s.hidden, s.layers, s.steps, s.batch) >= 1, "sdf sizes and steps must be >= 1")
    need(s.lr > 0 and s.eval_band > 0 and s.feature_scale > 0 and min(s.near_sigmas, default=0) > 0,
         "sdf.lr, eval_band, feature_scale and near_sigmas must be > 0")
    need(s.train_points >= 1000 and s.eval_points >= 100 and 0 <= s.uniform_fraction < 1,
         "sdf.train_points >= 1000, sdf.eval_points >= 100, sdf.uniform_fraction in [0, 1)")
    need(k.count >= 1 and k.max_views >= 0 and k.kmeans_restarts >= 1 and k.depth_tol > 0 and 0 <= k.clip_layer <= 4,
         "keypoints.count, kmeans_restarts >= 1, max_views >= 0, depth_tol > 0, clip_layer in [0, 4]")
    need(len(k.geometric_weights) == 5 and min(k.geometric_weights) >= 0 and sum(k.geometric_weights) > 0,
         "keypoints.geometric_weights must be 5 non-negative numbers, not all 0")
