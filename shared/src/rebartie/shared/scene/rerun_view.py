"""Log a scene and its ground truth to a Rerun recording (rerun is imported lazily).

Entities under `scene/`: `points` (coloured by label, named in an annotation context),
`scan` (the scan's own colours), `bars` (axes as lines), `nodes` (centers labelled with the
tying index), `poses/<index>` (tying poses as transforms, with the tying gun drawn at each),
`camera` (its pose and pinhole). Scenes follow one another on the `scene` timeline.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rebartie.shared.gun import gun_mesh
from rebartie.shared.scene.simulate import Scene
from rebartie.shared.scene.truth import LABEL_NAMES
from rebartie.shared.se3 import matrix_to_pose

LABEL_COLORS = {0: (214, 96, 36), 1: (70, 120, 220), 2: (250, 220, 40)}
POINT_RADIUS_M = 0.0015
AXIS_LENGTH_M = 0.04


def open_recording(path: str | Path, application_id: str = "rebartie-scenes"):
    """A `rr.RecordingStream` that saves to the `.rrd` file `path`."""
    import rerun as rr

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    recording = rr.RecordingStream(application_id)
    recording.save(str(path))
    recording.log(
        "scene/points",
        rr.AnnotationContext(
            [(value, name, LABEL_COLORS[value]) for value, name in LABEL_NAMES.items()]
        ),
        static=True,
    )
    return recording


def log_scene(recording, scene: Scene, step: int = 0) -> None:
    """Log `scene` with its ground truth at `step` of the `scene` timeline."""
    import rerun as rr

    recording.set_time("scene", sequence=step)
    recording.log(
        "scene/points", rr.Points3D(scene.points, class_ids=scene.labels, radii=POINT_RADIUS_M)
    )
    recording.log(
        "scene/scan", rr.Points3D(scene.points, colors=scene.colors, radii=POINT_RADIUS_M)
    )
    strips = [
        [bar.point - bar.length / 2 * bar.direction, bar.point + bar.length / 2 * bar.direction]
        for bar in scene.bars
    ]
    recording.log("scene/bars", rr.LineStrips3D(strips, radii=[b.radius for b in scene.bars]))
    centers = np.array([node.center for node in scene.nodes])
    recording.log(
        "scene/nodes",
        rr.Points3D(
            centers, radii=0.006, colors=(40, 220, 80), labels=[str(n.index) for n in scene.nodes]
        ),
    )
    _log_poses(recording, scene)
    _log_camera(recording, scene)


def _log_poses(recording, scene: Scene) -> None:
    """Each node's tying pose as a transform with axes arrows and the gun mesh under it."""
    import rerun as rr

    vertices, triangles = gun_mesh()
    recording.log("scene/poses", rr.Clear(recursive=True))
    for node in scene.nodes:
        position, quat = matrix_to_pose(node.pose)
        path = f"scene/poses/{node.index}"
        recording.log(
            path, rr.Transform3D(translation=position, quaternion=rr.Quaternion(xyzw=quat))
        )
        recording.log(
            f"{path}/axes",
            rr.Arrows3D(
                vectors=np.eye(3) * AXIS_LENGTH_M, colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)]
            ),
        )
        recording.log(
            f"{path}/gun",
            rr.Mesh3D(
                vertex_positions=vertices, triangle_indices=triangles, albedo_factor=(150, 150, 160)
            ),
        )


def _log_camera(recording, scene: Scene) -> None:
    """The camera's pose and pinhole (optical axes: x right, y down, z forward)."""
    import rerun as rr

    camera = scene.camera
    position, quat = matrix_to_pose(camera.pose)
    recording.log(
        "scene/camera", rr.Transform3D(translation=position, quaternion=rr.Quaternion(xyzw=quat))
    )
    recording.log(
        "scene/camera",
        rr.Pinhole(
            focal_length=[camera.fx, camera.fy],
            principal_point=[camera.cx, camera.cy],
            width=camera.width,
            height=camera.height,
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.1,
        ),
    )
