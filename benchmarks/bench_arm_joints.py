"""What the ``amm`` arm's joints cost: a two-link arm with rigid, frictionless torque-driven
joints against the same arm with a joint spring and Coulomb friction, and with a prescribed
joint, as ratios measured in one process.

The arm of tests/test_arm_amm_joints.py's energy case, horizontal (link 1 0.5 m with a
0.1 kg housing offset 2 cm, link 2 0.4 m on a rotor geared 5:1; bearing damping at both
joints), 0.5 s, 4 modes per link, every run at the same fixed step (dt = 1e-4 s) and without
the validity checks, so that each ratio is the cost per RK4 step of the kernel's path
(``amm.arm_kernels._arm_rk4``): "plain" (rigid, frictionless), "spring + friction" (a rotor
coordinate at joint 2, stick/slip at both joints: the switches located in the step and the
holding torques while a rotor sticks), "prescribed" (joint 1 a SpinUp: a held coordinate, the
free block of M solved). Medians of interleaved rounds; printed with the steps, the friction
switches and the load average.

    python benchmarks/bench_arm_joints.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

from _timing import median_walls_interleaved  # noqa: E402

from flm_exu import BangBang, LinkParams, SpinUp, simulate  # noqa: E402
from flm_exu.arm import ArmParams  # noqa: E402

SETTINGS = dict(n_modes=4, dt=1e-4, max_truncation_error=None, max_stiffening_error=None,
                max_form_error=None)
T_END = 0.5


def cases() -> dict:
    link = LinkParams.from_preset("paper_table1")
    s1 = link.replace(length=0.5, payload_mass=0.1, payload_inertia=1e-5, payload_offset=0.02,
                      bearing_damping=1e-3)
    s2 = link.replace(length=0.4, payload_mass=0.02, rotor_inertia=2e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=1e-4)
    plain = ArmParams(segments=(s1, s2), joint_angles=(-0.3, 0.4))
    jointed = plain.replace(segments=(s1.replace(friction_torque=0.03),
                                      s2.replace(joint_stiffness=2.0, friction_torque=0.004)))
    torques = (BangBang(0.12, 0.05, 0.2, 0.35), BangBang(0.006, 0.1, 0.2, 0.3))
    return {"plain": (plain, torques), "spring + friction": (jointed, torques),
            "prescribed": (plain, (SpinUp(omega=1.0, t_ramp=0.25), torques[1]))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    runs, info = {}, {}
    for name, (arm, drives) in cases().items():
        r = simulate("amm", arm, drives, T_END, settings=SETTINGS)      # warm: compiled
        assert r.success, r.message
        info[name] = (r.stats["steps"], r.stats.get("events", 0))
        runs[name] = (lambda arm=arm, drives=drives:
                      simulate("amm", arm, drives, T_END, settings=SETTINGS))
    walls = median_walls_interleaved(runs, args.repeats)
    base = walls["plain"]
    print(f"amm two-link arm, {T_END} s at dt = {SETTINGS['dt']} s, 4 modes a link, "
          f"unchecked; median of {args.repeats} interleaved rounds; "
          f"load average {os.getloadavg()}")
    for name, wall in walls.items():
        steps, events = info[name]
        print(f"  {name:18s} {wall:7.3f} s  ÷ plain {wall / base:5.2f}   "
              f"({steps} steps, {events} friction switches)")


if __name__ == "__main__":
    main()
