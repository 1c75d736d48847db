"""LASMAP Match: self-location by matching corners (paper, section 2.1), and ICP beside it.

``match_views`` is the paper's method (hypothesis generation, EKF verification, odometry for
symmetric ties, refusal where information lacks); ``icp_register`` is the scan-registration
baseline (open3d point-to-plane with 2D normals). See docs/matching.md.
"""

from diktiometric.lasmap.matching.ekf import estimate_displacement, estimate_displacement_sequential
from diktiometric.lasmap.matching.icp import IcpConfig, IcpResult, icp_register
from diktiometric.lasmap.matching.matcher import (
    MATCHED,
    REFUSED,
    MatchConfig,
    MatchResult,
    match_views,
)
from diktiometric.lasmap.matching.scan_to_map import PlaceMap, ScanToMapConfig, register_scan

__all__ = [
    "MATCHED",
    "REFUSED",
    "IcpConfig",
    "IcpResult",
    "MatchConfig",
    "MatchResult",
    "PlaceMap",
    "ScanToMapConfig",
    "estimate_displacement",
    "estimate_displacement_sequential",
    "icp_register",
    "match_views",
    "register_scan",
]
