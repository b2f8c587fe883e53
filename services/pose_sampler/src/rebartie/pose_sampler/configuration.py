"""Configuration of a pose-sampler model: architecture, diffusion, data, sampling, training.

Every length is in metres. One `SamplerModelConfig` is written next to the weights as
`config.json`, so a checkpoint alone rebuilds its model and its sampler.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from e3nn import o3

from rebartie.pose_sampler.diffusion import DiffusionSchedule
from rebartie.shared import NODE_CROP_RADIUS_M
from rebartie.shared.tool import ToolGeometry

MODEL_NAMES = ("node", "predetect")
CONTEXTS = ("crop", "scene")


def gun_keypoints(reach_m: float, behind_m: float, body_m: float, between: bool = True) -> tuple:
    """Static query points of the tying gun in its frame, `reach_m` out in the bars' plane.

    Origin at the tying point, +z the approach, the bars along the diagonals x = +-y: the
    tying point, four points on the bars' lines and (if `between`) four between them,
    one `behind_m` behind the node where the jaws close, one `body_m` towards the body.
    The points on the bars are the lever arms for turns. Their features are learnt, as in
    the original's pick model.
    """
    d = reach_m / 2**0.5
    plane = [(d, d), (-d, -d), (d, -d), (-d, d)]
    if between:
        plane += [(reach_m, 0), (-reach_m, 0), (0, reach_m), (0, -reach_m)]
    points = [(0.0, 0.0, 0.0)] + [(x, y, 0.0) for x, y in plane]
    return (*points, (0.0, 0.0, behind_m), (0.0, 0.0, -body_m))


# the node model reads its field at 7 points: each is read at every Langevin step of
# every sample, and the 11-point gun with 16x0e+8x1e+4x2e features was 1.7x slower for
# the same accuracy once the pose is refined on the bars and anchored on the center
GUN_KEYPOINTS_M = gun_keypoints(0.03, 0.02, 0.025, between=False)


def _positive(owner: object, *names: str) -> None:
    """Raise ValueError naming the first of `names` that is not a positive number."""
    for name in names:
        value = getattr(owner, name)
        if not value > 0:
            raise ValueError(f"{type(owner).__name__}.{name} must be positive, got {value!r}")


@dataclass
class ModelConfig:
    """The score model: irreps, graph radii (metres) and the static gun keypoints."""

    length_unit_m: float = 0.01  # the model computes in centimetres
    irreps_hidden: str = "8x0e+4x1e+2x2e"
    irreps_key: str = "8x0e+4x1e+2x2e"
    sh_lmax: int = 2
    radial_basis: int = 8
    radial_hidden: int = 32
    time_features: int = 16
    scene_layers: int = 2
    scene_radius_m: float = 0.012
    scene_neighbors: float = 16.0  # typical neighbour count: message sums are divided by sqrt
    fine_radius_m: float = 0.02
    fine_neighbors: float = 24.0
    coarse_points: int = 16
    coarse_pool_radius_m: float = 0.03
    coarse_radius_m: float = 0.15
    coarse_neighbors: float = 16.0
    keypoints_m: tuple[tuple[float, float, float], ...] = GUN_KEYPOINTS_M

    def __post_init__(self) -> None:
        _positive(self, "length_unit_m", "scene_radius_m", "fine_radius_m", "coarse_radius_m")
        _positive(self, "coarse_pool_radius_m", "scene_layers", "coarse_points", "radial_basis")
        for name in ("irreps_hidden", "irreps_key"):
            irreps = o3.Irreps(getattr(self, name))
            if any(ir.p != 1 for _, ir in irreps):
                raise ValueError(f"ModelConfig.{name} must hold even irreps only: {irreps}")
        self.keypoints_m = tuple(tuple(float(c) for c in point) for point in self.keypoints_m)
        if not self.keypoints_m or any(len(point) != 3 for point in self.keypoints_m):
            raise ValueError(f"ModelConfig.keypoints_m must be 3D points, got {self.keypoints_m}")


@dataclass
class DataConfig:
    """What the model sees of a cloud: a ball crop (or the whole scene), voxel-downsampled."""

    voxel_m: float = 0.005
    max_points: int = 400
    crop_radius_m: float | None = NODE_CROP_RADIUS_M  # None: the whole scene
    # "crop": the cloud the caller gives (perception's rebar crop); "scene": every scan
    # point within crop_radius_m of the node center, obstacles and formwork included, so a
    # model taught on real scans sees what made the demonstrator turn the gun
    context: str = "crop"

    def __post_init__(self) -> None:
        _positive(self, "voxel_m", "max_points")
        if self.context not in CONTEXTS:
            raise ValueError(f"DataConfig.context: one of {CONTEXTS}, not {self.context!r}")
        if self.crop_radius_m is not None:
            _positive(self, "crop_radius_m")


@dataclass
class SamplingConfig:
    """Annealed Langevin dynamics on SE(3) and the ranking of its samples."""

    n_samples: int = 8
    views: int = 4  # samples are split over this many turned copies of the cloud
    n_steps: int = 40
    refine_steps: int = 10
    step_fraction: float = 0.5  # Langevin step as a fraction of the noise variance at t
    temperature: float = 1.0  # scale of the Langevin noise (0: deterministic descent)
    seed_region: str = "gaussian"  # "gaussian" around the cloud's mean, or "box": its bounds
    # clouds in the scan frame, whose origin is the sensor: turn samples whose z points
    # towards it half a turn about x (the gun approaches from the camera's side)
    face_away_from_origin: bool = False
    symmetry_order: int = 4  # quarter turns about the approach axis give the same pose
    agree_m: float = 0.004  # two samples agree within these distances
    agree_rad: float = 0.07
    refine_on_bars: bool = True  # fit the chosen pose to the two bars of its cloud
    # a given node center replaces the model's tying point within this distance (None: off):
    # the node model lands up to ~12 mm off on some crops (every sample alike), while the
    # next node of a mesh is at least 100 mm away
    anchor_m: float | None = 0.02
    # the demonstrated tying poses relative to their node's bar frame (xyzw quaternions;
    # module `taught`); empty: the habit of the simulator's demonstrations, normal and
    # bisector, which the review settles every pose on
    taught_quats_xyzw: tuple[tuple[float, float, float, float], ...] = ()
    # a pose relative to its node within this of taught ones takes their mean (the bars'
    # frame is fitted to a fraction of a degree, the model's own turn to a few degrees)
    snap_rad: float = 0.21
    # the tool the gun's clearance is judged with (`rebartie.shared.tool`, its `to_dict`;
    # a demonstrations folder's tool.json); None: the shipped bisector-gun check
    tool: dict | None = None

    def __post_init__(self) -> None:
        _positive(self, "n_samples", "views", "n_steps", "step_fraction", "symmetry_order")
        if self.tool is not None:
            self.tool = ToolGeometry.from_dict(self.tool, "SamplingConfig.tool").to_dict()
        _positive(self, "agree_m", "agree_rad", "snap_rad")
        self.taught_quats_xyzw = tuple(tuple(float(c) for c in q) for q in self.taught_quats_xyzw)
        if any(
            len(q) != 4 or abs(sum(c * c for c in q) - 1.0) > 1e-3 for q in self.taught_quats_xyzw
        ):
            raise ValueError(
                "SamplingConfig.taught_quats_xyzw must hold unit quaternions (x, y, z, w)"
            )
        if self.anchor_m is not None:
            _positive(self, "anchor_m")
        if self.refine_steps < 0 or self.temperature < 0:
            raise ValueError("SamplingConfig.refine_steps and temperature must be >= 0")
        if self.seed_region not in ("gaussian", "box"):
            raise ValueError(
                f"SamplingConfig.seed_region: 'gaussian' or 'box', not {self.seed_region!r}"
            )


@dataclass
class TrainConfig:
    """Denoising score matching from a few demonstrations of a simulator suite."""

    suite: str = "train-2"
    demos: int = 10
    steps: int = 1500
    demos_per_step: int = 5  # a random subset of the demonstrations per step
    poses_per_demo: int = 16
    learning_rate: float = 3e-3
    final_learning_rate: float = 1e-4
    seed: int = 0
    center_jitter_m: float = 0.004  # crops are cut around jittered truth centers
    point_jitter_m: float = 0.0005
    max_dropout: float = 0.3  # up to this fraction of the points is dropped per step
    demos_dir: str | None = None  # the user's demonstrations (`demos`), instead of `suite`
    # start from the committed checkpoint of this model (None: from scratch): it already
    # finds the bars and the camera side, a few hundred steps teach it the habit
    init_from: str | None = None

    def __post_init__(self) -> None:
        _positive(self, "demos", "steps", "demos_per_step", "poses_per_demo", "learning_rate")
        if not 0 <= self.max_dropout < 1:
            raise ValueError(f"TrainConfig.max_dropout must be in [0, 1), got {self.max_dropout}")


@dataclass
class SamplerModelConfig:
    """Everything a checkpoint needs: the model, its diffusion, data, sampling and training."""

    name: str = "node"
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionSchedule = field(default_factory=DiffusionSchedule)
    data: DataConfig = field(default_factory=DataConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        """Plain JSON-ready dict of every field."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SamplerModelConfig:
        """Rebuild from `to_dict` output; unknown keys are refused by name."""
        parts = {"model": ModelConfig, "diffusion": DiffusionSchedule, "data": DataConfig}
        parts |= {"sampling": SamplingConfig, "train": TrainConfig}
        unknown = set(data) - {"name", *parts}
        if unknown:
            raise ValueError(f"unknown config sections: {sorted(unknown)}")
        values = {"name": data.get("name", "node")}
        for key, kind in parts.items():
            section = dict(data.get(key, {}))
            known = {f.name for f in fields(kind)}
            if set(section) - known:
                raise ValueError(f"unknown keys in {key}: {sorted(set(section) - known)}")
            if key == "model" and "keypoints_m" in section:
                section["keypoints_m"] = tuple(tuple(p) for p in section["keypoints_m"])
            if key == "sampling" and "taught_quats_xyzw" in section:
                section["taught_quats_xyzw"] = tuple(map(tuple, section["taught_quats_xyzw"]))
            values[key] = kind(**section)
        return cls(**values)


def default_config(name: str) -> SamplerModelConfig:
    """The configuration the committed checkpoint of model `name` was trained with."""
    if name == "node":
        # 4 samples over 2 turned views, 20 annealed + 10 refining steps: the refinement
        # on the bars sets the angle and perception's center the tying point, so the
        # model only has to land on the right node, the right side, within 35 degrees;
        # 4 views and 40 + 10 steps took 1.6x the time for the same R_s
        return SamplerModelConfig(
            name="node",
            sampling=SamplingConfig(n_samples=4, views=2, n_steps=20, refine_steps=10),
            train=TrainConfig(steps=3000),
        )
    if name == "predetect":
        # whole scans: a coarse voxel grid, metre-scale noise, seeds over the scan's box;
        # at most 3000 points, one view and 4 samples. 8000 points, 4 views, 16 samples
        # were no closer to the nodes on 9 test scenes (median 11 cm vs 5 cm) for 4x the
        # time; 8 samples on 30 test scenes: median 4.7 vs 6.2 cm, p90 56 vs 25 cm, every
        # node found by perception either way, for 1.3x the time
        return SamplerModelConfig(
            name="predetect",
            model=ModelConfig(
                irreps_hidden="16x0e+8x1e+4x2e",
                irreps_key="16x0e+8x1e+4x2e",
                keypoints_m=gun_keypoints(0.06, 0.04, 0.05),
                scene_radius_m=0.06,
                scene_neighbors=12.0,
                fine_radius_m=0.1,
                fine_neighbors=20.0,
                coarse_points=32,
                coarse_pool_radius_m=0.2,
                coarse_radius_m=1.5,
            ),
            diffusion=DiffusionSchedule(angular_scale=2.0, linear_scale_m=0.2, t_min=0.005),
            data=DataConfig(voxel_m=0.025, max_points=3000, crop_radius_m=None),
            sampling=SamplingConfig(
                n_samples=4,
                views=1,
                seed_region="box",
                face_away_from_origin=True,
                agree_m=0.03,
                agree_rad=0.3,
                refine_on_bars=False,  # a whole scan: no two bars to fit
                anchor_m=None,  # nor one node center
            ),
            train=TrainConfig(suite="train-1", steps=800, demos_per_step=4, center_jitter_m=0.0),
        )
    raise ValueError(f"unknown model {name!r}: choose one of {', '.join(MODEL_NAMES)}")
