"""rebartie perception: find, check and order the rebar nodes of a scan (paper III-B-D).

`perceive(points, t_prev=None, up=(0, 0, 1), params=None, order="paper")` returns a
`PerceptionResult` with `DetectedNode`s in tying order and the debug layers.
"""

from rebartie.perception.params import PerceptionParams, PerceptionParamsError
from rebartie.perception.pipeline import FALLBACK_SOURCE, perceive
from rebartie.perception.result import DetectedNode, PerceptionResult

__all__ = [
    "FALLBACK_SOURCE",
    "DetectedNode",
    "PerceptionParams",
    "PerceptionParamsError",
    "PerceptionResult",
    "perceive",
]
