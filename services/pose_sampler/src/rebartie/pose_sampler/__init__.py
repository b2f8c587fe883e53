"""rebartie pose sampler: Diffusion-EDF, a bi-equivariant diffusion model of tying poses on SE(3).

`load_sampler("node")` gives a `PoseSampler` whose `sample(crops)` returns a `PoseEstimate`
per crop; `rebartie train` retrains the committed checkpoints.
"""

from rebartie.pose_sampler.sampler import PoseEstimate, PoseSampler, load_sampler

__all__ = ["PoseEstimate", "PoseSampler", "load_sampler"]
