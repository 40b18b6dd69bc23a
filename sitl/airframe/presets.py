"""Airframe presets: the physical parameters of a quadrotor X, with their sources.

Frames: body FRD (x forward, y right, z down). Rotors are numbered as PX4 numbers a quad X
(CA_ROTOR0..3: front-right, rear-left, front-left, rear-right); ``yaw_sign`` is the sign of a
rotor's reaction torque about body z (down): +1 for the counter-clockwise rotors 0 and 1 (seen
from above), -1 for the clockwise ones. Thrust and reaction torque go with rotor speed squared:
``T = k_thrust ω²``, ``Q = k_torque ω²``, with ``k_thrust = thrust_max_n / ω_max²``.

* ``sih_quadx`` — PX4's own simulator SIH, airframe 10040_sihsim_quadx: SIH_MASS 1.0 kg,
  SIH_IXX/IYY/IZZ 0.025/0.025/0.030 kg m², SIH_T_MAX 5.0 N and SIH_Q_MAX 0.1 N m per rotor,
  SIH_L_ROLL = SIH_L_PITCH 0.2 m, SIH_KDV 1.0 N/(m/s) linear drag, SIH_KDW 0.025 N m/(rad/s)
  angular damping, SIH_T_TAU 0.05 s motor time constant
  (PX4-Autopilot ``src/modules/simulation/simulator_sih/sih_params.yaml``). SIH has no rotor
  speed; ω_max = 1000 rad/s is rotorpy's choice for the same airframe
  (``rotorpy.vehicles.px4_sihsim_quadx_params``: k_eta 5e-6, k_m 1e-7, which give the same
  T_MAX and Q_MAX). Rotor radius (0.1 m, for the wake model) is a 8-inch propeller's.
* ``qdrone`` — the paper's Quanser QDrone class: about 1.1 kg with battery, 0.5 m across with
  propellers (Quanser's QDrone product sheet). Arm 0.15 m per axis (0.42 m motor to motor),
  5-inch propellers (0.064 m radius), 6 N per rotor (thrust/weight ≈ 2.2), motor time constant
  0.04 s; inertia from point masses (four 60 g motors at the arms plus a 0.6 kg central box,
  20 × 20 × 10 cm, plus the battery) — estimated, not measured; drag like SIH's scaled by
  frontal area.
"""

from __future__ import annotations

from dataclasses import dataclass

GRAVITY_M_S2 = 9.81
AIR_DENSITY_KG_M3 = 1.225


@dataclass(frozen=True)
class Airframe:
    """A quadrotor X's physical parameters (SI units, body FRD)."""

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]  # Ixx, Iyy, Izz (products of inertia zero)
    arm_x_m: float  # |x| of every rotor (half the front-rear motor distance)
    arm_y_m: float  # |y| of every rotor (half the left-right motor distance)
    thrust_max_n: float  # per rotor, at omega_max
    torque_max_nm: float  # reaction torque per rotor, at omega_max
    motor_tau_s: float  # first-order rotor-speed time constant
    drag_linear_n_s_m: float  # linear drag on the air-relative velocity (SIH_KDV)
    drag_quadratic: tuple[float, float, float]  # body-axis quadratic drag, N/(m/s)²
    angular_damping_nm_s: float  # SIH_KDW
    rotor_radius_m: float
    omega_max_rad_s: float = 1000.0
    source: str = ""

    @property
    def k_thrust(self) -> float:
        return self.thrust_max_n / self.omega_max_rad_s**2

    @property
    def k_torque(self) -> float:
        return self.torque_max_nm / self.omega_max_rad_s**2

    @property
    def rotor_xy_m(self) -> tuple[tuple[float, float], ...]:
        """(x, y) of rotors 0..3 (PX4 numbering: FR, RL, FL, RR)."""
        x, y = self.arm_x_m, self.arm_y_m
        return ((x, y), (-x, -y), (x, -y), (-x, y))

    @property
    def yaw_sign(self) -> tuple[float, float, float, float]:
        return (1.0, 1.0, -1.0, -1.0)

    @property
    def hover_thrust(self) -> float:
        """Normalised collective thrust (0..1) that holds the airframe in the air."""
        return self.mass_kg * GRAVITY_M_S2 / (4.0 * self.thrust_max_n)

    @property
    def disc_area_m2(self) -> float:
        """Total rotor disc area (four rotors)."""
        return 4.0 * 3.141592653589793 * self.rotor_radius_m**2


PRESETS: dict[str, Airframe] = {
    "sih_quadx": Airframe(
        name="sih_quadx", mass_kg=1.0, inertia_kg_m2=(0.025, 0.025, 0.030), arm_x_m=0.2,
        arm_y_m=0.2, thrust_max_n=5.0, torque_max_nm=0.1, motor_tau_s=0.05,
        drag_linear_n_s_m=1.0, drag_quadratic=(0.0, 0.0, 0.0), angular_damping_nm_s=0.025,
        rotor_radius_m=0.1, source="PX4 SIH sih_params.yaml; rotorpy px4_sihsim_quadx_params",
    ),
    "qdrone": Airframe(
        name="qdrone", mass_kg=1.12, inertia_kg_m2=(0.010, 0.010, 0.018), arm_x_m=0.15,
        arm_y_m=0.15, thrust_max_n=6.0, torque_max_nm=0.1, motor_tau_s=0.04,
        drag_linear_n_s_m=0.8, drag_quadratic=(0.0, 0.0, 0.0), angular_damping_nm_s=0.01,
        rotor_radius_m=0.064, source="Quanser QDrone class (0.5 m, ~1.1 kg); estimated inertia",
    ),
}
DEFAULT_PRESET = "sih_quadx"
