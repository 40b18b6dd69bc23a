"""The vehicle's parameters: the small PX4 subset it understands, and their wire encoding.

Parameters are addressed by name or by index (the order of :func:`default_params`, as in
PARAM_VALUE.param_index). Floats travel as REAL32; integer parameters travel as INT32 *byte-wise*
inside the float field, as PX4 does (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), so a
ground station that knows the convention reads 4 and not 5.6e-45. The PARAM_* message exchange
itself is in ``sitl.mavlink_io``.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Mapping
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

# PARAM_SET.param_type values whose value is an integer sent byte-wise in the float field
INT_PARAM_TYPES = frozenset({
    mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT16,
    mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT32, mavlink.MAV_PARAM_TYPE_INT32,
})

REAL32: int = mavlink.MAV_PARAM_TYPE_REAL32
INT32: int = mavlink.MAV_PARAM_TYPE_INT32

# PX4 COM_OBL_RC_ACT values (offboard-loss action); the others behave as Hold here
PX4_OBL_ACT_LAND = 4
PX4_OBL_ACT_HOLD = 5
# GF_ACTION the vehicle starts with: Hold (older PX4 releases default to 1, warning only)
PX4_GF_ACTION_HOLD = 2


@dataclass
class Param:
    name: str
    value: float
    is_int: bool = False
    read_only: bool = False
    minimum: float = -math.inf
    maximum: float = math.inf

    @property
    def wire_type(self) -> int:
        return INT32 if self.is_int else REAL32

    @property
    def wire_value(self) -> float:
        """PARAM_VALUE.param_value: the float, or the int's bytes read as a float."""
        return int_as_float(int(self.value)) if self.is_int else self.value

    def decode(self, wire_value: float, wire_type: int) -> float:
        """PARAM_SET.param_value → value (integer types arrive byte-wise, REAL32 as is)."""
        if self.is_int and wire_type in INT_PARAM_TYPES:
            return float(float_as_int(wire_value))
        return float(wire_value)

    def accepts(self, v: float) -> bool:
        return not self.read_only and math.isfinite(v) and self.minimum <= v <= self.maximum

    def set(self, v: float) -> None:
        self.value = float(int(v)) if self.is_int else v


def default_params(sysid: int, offboard_loss: str) -> list[Param]:
    """The small PX4 parameter set the vehicle understands (order = PARAM index)."""
    return [
        Param("MIS_TAKEOFF_ALT", 2.5, minimum=0.5, maximum=100.0),
        Param("COM_OF_LOSS_T", 1.0, minimum=0.1, maximum=60.0),
        Param(name="COM_OBL_RC_ACT",
              value=float(PX4_OBL_ACT_LAND if offboard_loss == "land" else PX4_OBL_ACT_HOLD),
              is_int=True, read_only=False, minimum=0, maximum=7),
        Param("COM_DISARM_LAND", 2.0, minimum=-1.0, maximum=20.0),
        Param("COM_DISARM_PRFLT", 10.0, minimum=-1.0, maximum=60.0),
        Param("MPC_XY_VEL_MAX", 12.0, minimum=0.5, maximum=30.0),
        Param("MPC_XY_CRUISE", 5.0, minimum=0.5, maximum=30.0),
        Param("MPC_ACC_HOR_MAX", 5.0, minimum=0.5, maximum=20.0),
        Param("MPC_ACC_UP_MAX", 4.0, minimum=0.5, maximum=15.0),
        Param("MPC_ACC_DOWN_MAX", 3.0, minimum=0.5, maximum=15.0),
        Param("MPC_Z_VEL_MAX_UP", 3.0, minimum=0.5, maximum=8.0),
        Param("MPC_Z_VEL_MAX_DN", 1.5, minimum=0.5, maximum=4.0),
        Param("MPC_TKO_SPEED", 1.5, minimum=0.5, maximum=5.0),
        Param("MPC_LAND_SPEED", 0.7, minimum=0.2, maximum=3.0),
        Param("RTL_RETURN_ALT", 5.0, minimum=0.0, maximum=150.0),
        Param(name="MAV_SYS_ID", value=float(sysid), is_int=True, read_only=True, minimum=1,
              maximum=254),
        # geofence (sitl.fence): breach action (0 none, 1 warning, 2 hold, 3 return,
        # 4 terminate, 5 land) and PX4's distance limits from home (0 = off)
        Param(name="GF_ACTION", value=float(PX4_GF_ACTION_HOLD), is_int=True, read_only=False,
              minimum=0, maximum=5),
        Param("GF_MAX_HOR_DIST", 0.0, minimum=0.0, maximum=10_000.0),
        Param("GF_MAX_VER_DIST", 0.0, minimum=0.0, maximum=10_000.0),
        *cascade_params(),
    ]


# PX4 v1.15 defaults of the multicopter cascade (mc_pos_control, mc_att_control,
# mc_rate_control parameter files): flown by ``--model multirotor`` (``sitl.airframe``), served
# by both models. name -> (default, minimum, maximum)
CASCADE_DEFAULTS: dict[str, tuple[float, float, float]] = {
    "MPC_XY_P": (0.95, 0.0, 2.0), "MPC_Z_P": (1.0, 0.0, 1.5),
    "MPC_XY_VEL_P_ACC": (1.8, 1.2, 5.0), "MPC_XY_VEL_I_ACC": (0.4, 0.0, 60.0),
    "MPC_XY_VEL_D_ACC": (0.2, 0.1, 2.0), "MPC_Z_VEL_P_ACC": (4.0, 2.0, 15.0),
    "MPC_Z_VEL_I_ACC": (2.0, 0.2, 3.0), "MPC_Z_VEL_D_ACC": (0.0, 0.0, 2.0),
    "MPC_THR_HOVER": (0.5, 0.1, 0.8), "MPC_THR_MIN": (0.12, 0.05, 1.0),
    "MPC_THR_MAX": (1.0, 0.0, 1.0), "MPC_THR_XY_MARG": (0.3, 0.0, 0.5),
    "MPC_TILTMAX_AIR": (45.0, 20.0, 89.0),
    "MC_ROLL_P": (6.5, 0.0, 12.0), "MC_PITCH_P": (6.5, 0.0, 12.0), "MC_YAW_P": (2.8, 0.0, 5.0),
    "MC_YAW_WEIGHT": (0.4, 0.0, 1.0),
    "MC_ROLLRATE_P": (0.15, 0.01, 0.5), "MC_ROLLRATE_I": (0.2, 0.0, 10.0),
    "MC_ROLLRATE_D": (0.003, 0.0, 0.01), "MC_ROLLRATE_K": (1.0, 0.01, 5.0),
    "MC_PITCHRATE_P": (0.15, 0.01, 0.6), "MC_PITCHRATE_I": (0.2, 0.0, 10.0),
    "MC_PITCHRATE_D": (0.003, 0.0, 0.01), "MC_PITCHRATE_K": (1.0, 0.01, 5.0),
    "MC_YAWRATE_P": (0.2, 0.0, 0.6), "MC_YAWRATE_I": (0.1, 0.0, 10.0),
    "MC_YAWRATE_D": (0.0, 0.0, 0.01), "MC_YAWRATE_K": (1.0, 0.0, 5.0),
    "MC_RR_INT_LIM": (0.3, 0.0, 1.0), "MC_PR_INT_LIM": (0.3, 0.0, 1.0),
    "MC_YR_INT_LIM": (0.3, 0.0, 1.0),
    "MC_ROLLRATE_MAX": (220.0, 0.0, 1800.0), "MC_PITCHRATE_MAX": (220.0, 0.0, 1800.0),
    "MC_YAWRATE_MAX": (200.0, 0.0, 1800.0),
}


def cascade_params() -> list[Param]:
    """The cascade's parameters (MPC_USE_HTE an INT32: 1 = the hover-thrust estimator runs)."""
    out = [Param(n, d, minimum=lo, maximum=hi) for n, (d, lo, hi) in CASCADE_DEFAULTS.items()]
    out.append(Param("MPC_USE_HTE", 1.0, is_int=True, minimum=0, maximum=1))
    return out


def int_as_float(v: int) -> float:
    """PX4 sends INT32 parameters byte-wise inside the float field."""
    return float(struct.unpack("<f", struct.pack("<i", int(v)))[0])


def float_as_int(f: float) -> int:
    """Inverse of :func:`int_as_float`."""
    return int(struct.unpack("<i", struct.pack("<f", f))[0])


class ParamTable:
    """The parameter list with a name index. ``len(table)`` and ``table[i]`` as for a list."""

    def __init__(self, params: list[Param], overrides: Mapping[str, float] | None = None) -> None:
        self.params = params
        self._index = {p.name: i for i, p in enumerate(params)}
        for name, v in (overrides or {}).items():
            if name not in self._index:
                raise ValueError(f"unknown parameter {name}")
            params[self._index[name]].value = float(v)

    def __len__(self) -> int:
        return len(self.params)

    def __getitem__(self, i: int) -> Param:
        return self.params[i]

    def value(self, name: str) -> float:
        return self.params[self._index[name]].value

    def index(self, name: str, default: int | None = None) -> int | None:
        return self._index.get(name, default)
