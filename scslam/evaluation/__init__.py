"""Evaluation: trajectory metrics (KITTI odometry, ATE, RPE, snippet ATE), depth metrics, mesh
F-score, plots.

Library functions return values; the CLI prints them (``format_odometry_table``,
``format_depth_table``) and writes them (``write_odometry_report``, ``write_depth_report``).
"""

from scslam.evaluation.alignment import (
    ALIGN_MODES,
    Alignment,
    align_trajectory,
    fit_alignment,
    umeyama,
)
from scslam.evaluation.depth import (
    DEPTH_METRICS,
    INDOOR_DEPTH_RANGE,
    KITTI_DEPTH_RANGE,
    DepthErrors,
    DepthReport,
    ImageDepthErrors,
    compute_depth_errors,
    evaluate_depth,
    evaluate_depth_folders,
    format_depth_table,
    garg_crop_mask,
    write_depth_report,
)
from scslam.evaluation.kitti_odometry import (
    KITTI_LENGTHS,
    KITTI_STEP,
    KittiOdometryResult,
    LengthError,
    kitti_odometry_error,
    trajectory_distances,
)
from scslam.evaluation.map_score import (
    MeshEvaluation,
    fit_map_alignment,
    score_synthetic_mesh,
)
from scslam.evaluation.mesh import (
    MeshScore,
    fscore_from_distances,
    mesh_fscore,
    visible_points,
)
from scslam.evaluation.odometry import (
    OdometryReport,
    TumAssociation,
    associate_tum_files,
    evaluate_odometry,
    evaluate_odometry_files,
    format_odometry_table,
    read_trajectory_pair,
    trajectory_format_of,
    write_odometry_report,
)
from scslam.evaluation.plots import plot_segment_errors, plot_trajectories_top_view
from scslam.evaluation.trajectory_metrics import (
    ErrorStats,
    RpeResult,
    ScaleConsistency,
    SnippetResult,
    absolute_trajectory_error,
    path_length,
    relative_pose_error,
    snippet_ate,
    window_scale_factors,
)

__all__ = [
    "ALIGN_MODES",
    "DEPTH_METRICS",
    "INDOOR_DEPTH_RANGE",
    "KITTI_DEPTH_RANGE",
    "KITTI_LENGTHS",
    "KITTI_STEP",
    "Alignment",
    "DepthErrors",
    "DepthReport",
    "ErrorStats",
    "ImageDepthErrors",
    "KittiOdometryResult",
    "LengthError",
    "MeshEvaluation",
    "MeshScore",
    "OdometryReport",
    "RpeResult",
    "ScaleConsistency",
    "SnippetResult",
    "TumAssociation",
    "absolute_trajectory_error",
    "align_trajectory",
    "associate_tum_files",
    "compute_depth_errors",
    "evaluate_depth",
    "evaluate_depth_folders",
    "evaluate_odometry",
    "evaluate_odometry_files",
    "fit_alignment",
    "fit_map_alignment",
    "fscore_from_distances",
    "format_depth_table",
    "format_odometry_table",
    "garg_crop_mask",
    "kitti_odometry_error",
    "mesh_fscore",
    "path_length",
    "plot_segment_errors",
    "plot_trajectories_top_view",
    "read_trajectory_pair",
    "trajectory_format_of",
    "relative_pose_error",
    "score_synthetic_mesh",
    "snippet_ate",
    "window_scale_factors",
    "trajectory_distances",
    "umeyama",
    "visible_points",
    "write_depth_report",
    "write_odometry_report",
]
