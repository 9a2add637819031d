"""The real KITTI 2011_09_26 calibration, kept as numbers and written in the devkit's text format.

The values are those of KITTI raw's ``2011_09_26/calib_*.txt``; the files are
rebuilt from them (``%e`` with six decimals, as the originals are printed), so
the synthetic drives carry the same cameras, Velodyne and IMU mounting as the
real ones from that day.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bevmod_core.atomic import atomic_path
from bevmod_core.geometry import make_transform
from bevmod_core.kitti.calib import CAM_TO_CAM, IMU_TO_VELO, VELO_TO_CAM, Calibration, read_calibration

# fmt: off
# calib_cam_to_cam.txt, per camera 0..3: S, K, D, R, T, S_rect, R_rect, P_rect (row-major).
_CAMERAS: dict[int, dict[str, list[float]]] = {
    0: {
        "S": [1392, 512],
        "K": [984.2439, 0, 690.0, 0, 980.8141, 233.1966, 0, 0, 1],
        "D": [-0.3728755, 0.2037299, 0.002219027, 0.001383707, -0.07233722],
        "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
        "T": [2.573699e-16, -1.059758e-16, 1.614870e-16],
        "S_rect": [1242, 375],
        "R_rect": [0.9999239, 0.00983776, -0.007445048, -0.009869795, 0.9999421, -0.004278459, 0.007402527, 0.004351614, 0.9999631],
        "P_rect": [721.5377, 0, 609.5593, 0, 0, 721.5377, 172.854, 0, 0, 0, 1, 0],
    },
    1: {
        "S": [1392, 512],
        "K": [989.5267, 0, 702.0, 0, 987.8386, 245.559, 0, 0, 1],
        "D": [-0.3644661, 0.1790019, 0.001148107, -0.0006298563, -0.05314062],
        "R": [0.9993513, 0.01860866, -0.03083487, -0.01887662, 0.9997863, -0.008421873, 0.03067156, 0.008998467, 0.999489],
        "T": [-0.537, 0.004822061, -0.01252488],
        "S_rect": [1242, 375],
        "R_rect": [0.9996878, -0.008976826, 0.02331651, 0.008876121, 0.9999508, 0.004418952, -0.02335503, -0.004210612, 0.9997184],
        "P_rect": [721.5377, 0, 609.5593, -387.5744, 0, 721.5377, 172.854, 0, 0, 0, 1, 0],
    },
    2: {
        "S": [1392, 512],
        "K": [959.791, 0, 696.0217, 0, 956.9251, 224.1806, 0, 0, 1],
        "D": [-0.3691481, 0.1968681, 0.001353473, 0.0005677587, -0.06770705],
        "R": [0.9999758, -0.005267463, -0.004552439, 0.005251945, 0.9999804, -0.003413835, 0.004570332, 0.003389843, 0.9999838],
        "T": [0.05956621, 0.0002900141, 0.002577209],
        "S_rect": [1242, 375],
        "R_rect": [0.9998817, 0.01511453, -0.002841595, -0.01511724, 0.9998853, -0.000933851, 0.002827154, 0.0009766976, 0.9999955],
        "P_rect": [721.5377, 0, 609.5593, 44.85728, 0, 721.5377, 172.854, 0.2163791, 0, 0, 1, 0.002745884],
    },
    3: {
        "S": [1392, 512],
        "K": [903.7596, 0, 695.7519, 0, 901.9653, 224.2509, 0, 0, 1],
        "D": [-0.3639558, 0.1788651, 0.0006029694, -0.0003922424, -0.0538246],
        "R": [0.9995599, 0.01699522, -0.02431313, -0.01704422, 0.9998531, -0.001809756, 0.0242788, 0.002223358, 0.9997028],
        "T": [-0.473105, 0.00555147, -0.005250882],
        "S_rect": [1242, 375],
        "R_rect": [0.9998321, -0.007193136, 0.01685599, 0.007232804, 0.9999712, -0.002293585, -0.01683901, 0.002415116, 0.9998553],
        "P_rect": [721.5377, 0, 609.5593, -339.5242, 0, 721.5377, 172.854, 2.199936, 0, 0, 1, 0.002729905],
    },
}
_CORNER_DIST = 0.0995
# calib_velo_to_cam.txt: Velodyne -> unrectified camera 0.
_VELO_TO_CAM = {
    "R": [0.007533745, -0.9999714, -0.000616602, 0.01480249, 0.0007280733, -0.9998902, 0.9998621, 0.00752379, 0.01480755],
    "T": [-0.004069766, -0.07631618, -0.2717806],
}
# calib_imu_to_velo.txt: IMU/OXTS -> Velodyne.
_IMU_TO_VELO = {
    "R": [0.9999976, 0.0007553071, -0.002035826, -0.0007854027, 0.9998898, -0.01482298, 0.002024406, 0.01482454, 0.9998881],
    "T": [-0.8086759, 0.3195559, -0.7997231],
}
# fmt: on
_CALIB_TIMES = {
    CAM_TO_CAM: "09-Jan-2012 13:57:47",
    VELO_TO_CAM: "15-Mar-2012 11:37:16",
    IMU_TO_VELO: "25-May-2012 16:47:16",
}


def _line(key: str, values: list[float]) -> str:
    return f"{key}: " + " ".join(f"{float(v):.6e}" for v in values)


def calibration_texts() -> dict[str, str]:
    """File name -> content of the three calibration files of the date folder."""
    cam = [f"calib_time: {_CALIB_TIMES[CAM_TO_CAM]}", _line("corner_dist", [_CORNER_DIST])]
    for i, c in _CAMERAS.items():
        cam += [_line(f"{key}_0{i}", c[key]) for key in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect")]
    velo = [f"calib_time: {_CALIB_TIMES[VELO_TO_CAM]}", _line("R", _VELO_TO_CAM["R"]), _line("T", _VELO_TO_CAM["T"])]
    velo += [_line("delta_f", [0, 0]), _line("delta_c", [0, 0])]
    imu = [f"calib_time: {_CALIB_TIMES[IMU_TO_VELO]}", _line("R", _IMU_TO_VELO["R"]), _line("T", _IMU_TO_VELO["T"])]
    return {CAM_TO_CAM: "\n".join(cam) + "\n", VELO_TO_CAM: "\n".join(velo) + "\n", IMU_TO_VELO: "\n".join(imu) + "\n"}


def write_calibration(date_dir: Path) -> Calibration:
    """Write the three files into ``date_dir`` and read them back as the drives' readers will."""
    date_dir = Path(date_dir)
    for name, text in calibration_texts().items():
        with atomic_path(date_dir / name) as tmp:
            tmp.write_text(text)
    return read_calibration(date_dir)


def default_calibration() -> Calibration:
    """The `Calibration` the written files hold (the constants are exactly what the files print)."""
    arr = np.asarray
    return Calibration(
        P_rect={i: arr(c["P_rect"], dtype=np.float64).reshape(3, 4) for i, c in _CAMERAS.items()},
        R_rect={i: arr(c["R_rect"], dtype=np.float64).reshape(3, 3) for i, c in _CAMERAS.items()},
        S_rect={i: arr(c["S_rect"], dtype=np.float64) for i, c in _CAMERAS.items()},
        S={i: arr(c["S"], dtype=np.float64) for i, c in _CAMERAS.items()},
        K={i: arr(c["K"], dtype=np.float64).reshape(3, 3) for i, c in _CAMERAS.items()},
        D={i: arr(c["D"], dtype=np.float64) for i, c in _CAMERAS.items()},
        R={i: arr(c["R"], dtype=np.float64).reshape(3, 3) for i, c in _CAMERAS.items()},
        T={i: arr(c["T"], dtype=np.float64) for i, c in _CAMERAS.items()},
        T_cam0_velo=make_transform(arr(_VELO_TO_CAM["R"]).reshape(3, 3), _VELO_TO_CAM["T"]),
        T_velo_imu=make_transform(arr(_IMU_TO_VELO["R"]).reshape(3, 3), _IMU_TO_VELO["T"]),
    )


# KITTI's sensor heights above the road (the devkit's setup figure): Velodyne 1.73 m,
# the IMU 0.80 m below it (calib_imu_to_velo T_z), camera 2 about 1.65 m.
VELODYNE_HEIGHT_M = 1.73
IMU_HEIGHT_M = VELODYNE_HEIGHT_M + _IMU_TO_VELO["T"][2]
