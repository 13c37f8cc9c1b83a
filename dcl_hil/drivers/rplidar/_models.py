"""Numeric models shared by encoders and decoders (§5.3, §5.4), as look-up tables.

Variable-bit-scale distances, the SDK's optical angle offset of ultra capsules, and the Q6 → Q14
angle conversion: each formula is evaluated once over its whole domain at import.
"""

from __future__ import annotations

import numpy as np

from dcl_hil.drivers.rplidar._constants import Q6_FULL

_VBS_SCALED = np.array([3328, 1792, 1280, 512, 0], np.int64)
_VBS_TARGET = np.array([16384, 4096, 2048, 512, 0], np.int64)
_VBS_LEVEL = np.array([4, 3, 2, 1, 0], np.int64)


def _vbs_decode_formula(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    idx = np.argmax(v[..., None] >= _VBS_SCALED, axis=-1)
    level = _VBS_LEVEL[idx]
    return _VBS_TARGET[idx] + ((v - _VBS_SCALED[idx]) << level), level


VBS_DIST, VBS_LEVEL = _vbs_decode_formula(np.arange(4096, dtype=np.int64))


def vbs_decode(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Variable-bit-scale major (12 bits) -> (distance mm, level), by table."""
    v = np.asarray(v, np.int64) & 0xFFF
    return VBS_DIST[v], VBS_LEVEL[v]


def _vbs_encode_formula(d: np.ndarray) -> np.ndarray:
    idx = np.argmax(d[..., None] >= _VBS_TARGET, axis=-1)
    v = _VBS_SCALED[idx] + ((d - _VBS_TARGET[idx]) >> _VBS_LEVEL[idx])
    return np.minimum(v, 4095)


# every distance from 28656 mm on encodes to 4095, so this table covers all d >= 0
_VBS_ENC = _vbs_encode_formula(np.arange(28657, dtype=np.int64))


def vbs_encode(d_mm: np.ndarray) -> np.ndarray:
    """Distance mm -> 12-bit VBS value, flooring to the level's resolution ([OPEN] §5.3)."""
    d = np.asarray(d_mm, np.int64)
    if d.size and d.min() < 0:
        return _vbs_encode_formula(d)
    return _VBS_ENC[np.minimum(d, len(_VBS_ENC) - 1)]


_OFF_NEAR_Q16 = int(7.5 * 3.1415926535 * 65536 / 180)  # 8578
_OFF_FAR_Q16 = int(8 * 3.1415926535 * 65536 / 180)  # 9150


def _angle_offset_formula(q2: np.ndarray) -> np.ndarray:
    k2 = 98361 // np.maximum(q2, 1)
    off_rad = np.where(q2 < 200, _OFF_NEAR_Q16, _OFF_FAR_Q16 - (k2 << 6) - (k2**3 // 98304))
    return np.trunc(off_rad * 180 / 3.14159265).astype(np.int64)


# k2 = 98361 // q2 is 0 for every q2 above 98361, so a table up to 98362 covers all distances
OFF_TABLE = _angle_offset_formula(np.arange(98363, dtype=np.int64))
OFF_TABLE32 = OFF_TABLE.astype(np.int32)


def angle_offset_q16deg(dist_q2: np.ndarray) -> np.ndarray:
    """The SDK's optical angle offset (Q16 degrees) for ultra capsules, bit-exact (§5.4)."""
    return OFF_TABLE[np.clip(np.asarray(dist_q2, np.int64), 0, len(OFF_TABLE) - 1)]


def angle_offset_deg(dist_mm: np.ndarray) -> np.ndarray:
    """The optical offset model in degrees (raw encoder angle − true bearing), float."""
    return angle_offset_q16deg(np.round(np.asarray(dist_mm, float) * 4)) / 65536.0


Q14_OF_Q6 = (np.arange(Q6_FULL, dtype=np.int64) << 8) // 90


def q6_to_q14(angle_q6: np.ndarray) -> np.ndarray:
    """The SDK's `(angle_q6 << 8) / 90` for angles in [0, 360°), by table."""
    return Q14_OF_Q6[np.asarray(angle_q6, np.int64) % Q6_FULL]
