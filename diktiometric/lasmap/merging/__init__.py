"""LASMAP Merge (paper, section 2.2): integrate a local view into an extended view.

* ``build_topology`` — step A, the topological description of the new extended view;
* ``merge_wls`` — step B as the paper writes it, the Markov weighted least squares with
  external and internal relations (dense as written, or sparse; one step or iterated);
* ``merge_classical`` — the per-corner EKF fusion through D the paper argues against;
* ``FactorGraphPlace`` / ``merge_factor_graph`` — the place as a factor graph (iSAM2), D a
  variable.

All take the old extended view in the place frame, the local view in its own frame, the
matcher's ``(place_corner_id, view_corner_id)`` pairs and D = ``T_place_view`` with its
covariance, and return a ``MergeResult`` whose ``view`` is the new extended view.
"""

from diktiometric.lasmap.merging.classical import merge_classical
from diktiometric.lasmap.merging.common import MergeResult
from diktiometric.lasmap.merging.factor_graph import FactorGraphPlace, merge_factor_graph
from diktiometric.lasmap.merging.relations import DistanceMeasurement, view_distances
from diktiometric.lasmap.merging.topology import MergedCorner, MergeTopology, build_topology
from diktiometric.lasmap.merging.wls import merge_wls

__all__ = [
    "DistanceMeasurement",
    "FactorGraphPlace",
    "MergeResult",
    "MergeTopology",
    "MergedCorner",
    "build_topology",
    "merge_classical",
    "merge_factor_graph",
    "merge_wls",
    "view_distances",
]
