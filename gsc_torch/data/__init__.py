"""Reading trajectory logs: tracks, readers, ETH/UCY scenes and fixed-length windows.

This layer depends on numpy and torch only (matplotlib for :func:`obstacle_map`, ``rosbags`` for
:func:`read_rosbag`, both imported lazily).
"""

from .datasets import (
    DATA_ROOT_ENV,
    EXTRA_SCENES,
    SCENES,
    TEST_SCENES,
    data_root,
    eth_ucy_logs,
    find_data_root,
    leave_one_out,
    load_destinations,
    load_groups,
    load_homography,
    load_scene,
    obstacle_map,
    scene_files,
)
from .grid import SceneGrid, crowd_window, scene_grid
from .logs import LogSpec, as_log_spec, expand_paths, load_logs, recording_group
from .readers import (
    ANNOTATION_DT,
    LOG_FORMATS,
    read_csv,
    read_eth_ucy,
    read_log,
    read_obsmat,
    read_rosbag,
    read_trajnetpp,
)
from .resample import RecordingWarning, ResampleSummary, check_walking_speeds, resample_recording, resample_track, warn_short
from .synthetic import synthetic_walks
from .tracks import LogFormatError, ReadSummary, Recording, Track
from .windows import (
    TrajectoryWindows,
    WindowStats,
    concat_windows,
    extract_windows,
    neighbours_at,
)

__all__ = [
    # tracks
    "Track",
    "Recording",
    "ReadSummary",
    "LogFormatError",
    # readers
    "read_eth_ucy",
    "read_obsmat",
    "read_csv",
    "read_trajnetpp",
    "read_rosbag",
    "read_log",
    "LOG_FORMATS",
    "ANNOTATION_DT",
    # scenes
    "DATA_ROOT_ENV",
    "SCENES",
    "TEST_SCENES",
    "EXTRA_SCENES",
    "data_root",
    "find_data_root",
    "scene_files",
    "load_scene",
    "eth_ucy_logs",
    "leave_one_out",
    "load_destinations",
    "load_groups",
    "load_homography",
    "obstacle_map",
    # your own logs
    "LogSpec",
    "as_log_spec",
    "expand_paths",
    "load_logs",
    "recording_group",
    "RecordingWarning",
    "ResampleSummary",
    "resample_recording",
    "resample_track",
    "check_walking_speeds",
    "warn_short",
    # synthetic
    "synthetic_walks",
    # windows
    "TrajectoryWindows",
    "WindowStats",
    "extract_windows",
    "concat_windows",
    "neighbours_at",
    "crowd_window",
    "SceneGrid",
    "scene_grid",
]
