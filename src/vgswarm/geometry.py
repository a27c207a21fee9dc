"""Frames and rotations.

World frame: ENU (x east, y north, z up). Yaw ``psi`` is the heading of the nose measured
counter-clockwise from world +x. Body frame (paper Fig. 3): y along the nose, x to the right,
z up. All functions broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np


def body_to_world(vec_body: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """Rotate body-frame vectors ``(..., 2|3)`` into the world frame for heading ``yaw``."""
    vec_body = np.asarray(vec_body, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.array(vec_body, copy=True)
    # right = (sin, -cos), nose = (cos, sin)
    out[..., 0] = vec_body[..., 0] * s + vec_body[..., 1] * c
    out[..., 1] = -vec_body[..., 0] * c + vec_body[..., 1] * s
    return out


def world_to_body(vec_world: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """Rotate world-frame vectors ``(..., 2|3)`` into the body frame for heading ``yaw``."""
    vec_world = np.asarray(vec_world, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.array(vec_world, copy=True)
    out[..., 0] = vec_world[..., 0] * s - vec_world[..., 1] * c
    out[..., 1] = vec_world[..., 0] * c + vec_world[..., 1] * s
    return out


def tilt_rotation(roll: np.ndarray | float, pitch: np.ndarray | float) -> np.ndarray:
    """Level-from-body rotations ``(..., 3, 3)`` of a body frame tilted by ``roll`` (about the
    nose, positive right side down) and ``pitch`` (about the right axis, positive nose up):
    ``R @ v_body`` is ``v_body`` in the level frame of the same heading. Yaw, then pitch, then
    roll, as the autopilot's Euler angles."""
    roll, pitch = np.asarray(roll, float), np.asarray(pitch, float)
    if roll.shape != pitch.shape:  # (broadcasting costs more than the rotations of a few bodies)
        roll, pitch = np.broadcast_arrays(roll, pitch)
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    out = np.empty((*roll.shape, 3, 3))
    # R = R_x(pitch) @ R_y(roll): body x right, y nose, z up.
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = cr, 0.0, sr
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = sp * sr, cp, -sp * cr
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = -cp * sr, sp, cp * cr
    return out


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def clip_norm(vec: np.ndarray, max_norm: np.ndarray | float) -> np.ndarray:
    """Scale vectors along the last axis so that their norm is at most ``max_norm``."""
    length = norm(vec, axis=-1, keepdims=True)
    max_norm = np.asarray(max_norm, dtype=float)
    if max_norm.ndim:
        max_norm = max_norm[..., None]
    scale = np.minimum(1.0, max_norm / np.maximum(length, 1e-12))
    return vec * scale


def norm(vec: np.ndarray, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    """Euclidean norm along ``axis``: ``np.linalg.norm``'s own arithmetic for real arrays (so
    bit-identical) without its dispatch, which costs several microseconds a call on the hot path."""
    vec = np.asarray(vec, dtype=float)
    return np.sqrt(np.add.reduce(vec * vec, axis=axis, keepdims=keepdims))
