"""The two cameras: intrinsics (RealSense D435-like, Azure-Kinect-like) and view trajectories.

Camera frame: OpenCV (x right, y down, z forward), metres. Table frame: z up, top at z = 0.
A trajectory is (V,4,4) float64 camera->table poses looking at the table centre from an arc.
"""

from __future__ import annotations

import numpy as np

#: full-resolution 1280x720 intrinsics (fx, fy, cx, cy), like the GraspNet-1Billion cameras
FULL_SIZE = (1280, 720)
INTRINSICS_FULL: dict[str, tuple[float, float, float, float]] = {
    "realsense": (927.17, 927.37, 651.32, 349.62),
    "kinect": (631.55, 631.21, 638.43, 366.50),
}
#: per camera: distance to target (m), elevation range (deg), azimuth start and sweep (deg)
TRAJECTORIES: dict[str, dict[str, float]] = {
    "realsense": {"distance": 0.58, "elev0": 62.0, "elev1": 38.0, "azim0": -90.0, "sweep": 180.0},
    "kinect": {"distance": 0.62, "elev0": 58.0, "elev1": 40.0, "azim0": -80.0, "sweep": 170.0},
}


def intrinsics(camera: str, image_size: tuple[int, int]) -> np.ndarray:
    """(3,3) float64 pinhole matrix of ``camera`` scaled to ``image_size`` = (width, height) pixels."""
    fx, fy, cx, cy = INTRINSICS_FULL[camera]
    sx, sy = image_size[0] / FULL_SIZE[0], image_size[1] / FULL_SIZE[1]
    return np.array([[fx * sx, 0.0, cx * sx], [0.0, fy * sy, cy * sy], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4,4) camera->table pose of an OpenCV camera at ``eye`` looking at ``target`` (table frame, m)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def trajectory(camera: str, views: int, rng: np.random.Generator) -> np.ndarray:
    """(views,4,4) camera->table poses along the camera's arc (elevation falls as azimuth sweeps).

    The arc is the same shape for every scene; ``rng`` jitters the target and distance slightly,
    like a robot arm that never repeats exactly.
    """
    p = TRAJECTORIES[camera]
    t = np.linspace(0.0, 1.0, views) if views > 1 else np.zeros(1)
    azim = np.radians(p["azim0"] + p["sweep"] * t)
    elev = np.radians(p["elev0"] + (p["elev1"] - p["elev0"]) * t)
    dist = p["distance"] * (1 + rng.uniform(-0.03, 0.03, size=views))
    target = np.column_stack([rng.uniform(-0.01, 0.01, size=(views, 2)), np.full(views, 0.02)])
    eye = target + dist[:, None] * np.column_stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    return np.stack([look_at(eye[i], target[i]) for i in range(views)])


def relative_to_first(poses: np.ndarray) -> np.ndarray:
    """``camera_poses.npy``: (V,4,4) camera i -> camera 0, from camera->table ``poses``."""
    return np.linalg.inv(poses[0])[None] @ poses
