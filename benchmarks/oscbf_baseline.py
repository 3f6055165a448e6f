"""OSCBF's jitted safety filter (StanfordASL/oscbf, JAX) on many_rows.py's tabletop states.

Run by many_rows.py in an interpreter that has OSCBF's dependencies (jax 0.4.30,
jaxlib 0.4.30, cbfpy 0.0.1, qpax, six, lxml, trimesh, networkx, pillow; OSCBF itself
is not installed: its checkout is put on sys.path), e.g.

    python3 -m venv /tmp/oscbf-venv && /tmp/oscbf-venv/bin/pip install jax==0.4.30 \\
        jaxlib==0.4.30 cbfpy==0.0.1 qpax six lxml trimesh networkx pillow
    /tmp/oscbf-venv/bin/python benchmarks/oscbf_baseline.py CHECKOUT STATES.json

STATES.json: {"states": [[q..., qdot...], ...], "u_nominal": [[tau...], ...],
"ee_targets": [[18 values], ...], "obstacles": [2, 25, ...], "warmup": w}.
For each obstacle count N it builds the problem of OSCBF's
examples/cluttered_tabletop.py (our own copy of its barrier, written against
OSCBF's API: the 21 collision spheres of its Panda model against the first N
of 50 spheres drawn with numpy seed 0, plus one table row z >= 0.1 per robot
sphere; alpha = 10 h at both levels; torque control, OSCBFTorqueConfig's
defaults as the example has them: relaxed rows, cbfpy's qpax solver at
tolerance 1e-3), compiles it, prints one JSON line {"ready": ..., "jax",
"cbfpy", "rows": {N: rows}}, then serves blocks, so the caller can
interleave them with its own (the machine's load moves):

- `filter N START STOP`: `jax.jit(cbf.safety_filter)(z, u_nominal)` (the
  nominal torque given, as this library's update is given it), timed per
  call with `block_until_ready` on states START..STOP-1;
- `controller N START STOP`: the example's whole jitted
  `compute_torque_control(z, z_ee_des)` (its operational-space nominal
  controller, then the filter);
- `quit`.

Each block answers one JSON line: {"us": [per-call µs], "u": [torques]}.
"""

import json
import os
import sys
import time

os.environ.setdefault("JAX_ENABLE_X64", "True")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import warnings

warnings.filterwarnings("ignore")


def main(checkout, path):
    sys.path.insert(0, checkout)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from cbfpy import CBF
    from oscbf.core.controllers import PoseTaskTorqueController
    from oscbf.core.manipulator import load_panda
    from oscbf.core.oscbf_configs import OSCBFTorqueConfig

    with open(path) as f:
        data = json.load(f)
    states = np.array(data["states"])
    u_nominal = np.array(data["u_nominal"])
    targets = np.array(data["ee_targets"])
    warmup = int(data["warmup"])
    robot = load_panda()
    z_min = 0.1
    # the example's draw of 50 obstacle spheres, as the example writes it
    np.random.seed(0)  # noqa: NPY002 (the example's own code)
    all_positions = np.random.uniform(  # noqa: NPY002 (the example's own code)
        low=[0.2, -0.4, 0.1], high=[0.8, 0.4, 0.3], size=(50, 3))
    all_radii = np.random.uniform(low=0.01, high=0.1, size=(50,))  # noqa: NPY002 (the same)

    @jax.tree_util.register_static
    class Collisions(OSCBFTorqueConfig):
        """The example's barrier: every robot sphere against every obstacle, and the table."""

        def __init__(self, positions, radii):
            self.positions, self.radii = np.atleast_2d(positions), np.ravel(radii)
            super().__init__(robot)

        def h_2(self, z, **kwargs):
            spheres = self.robot.link_collision_data(z[:self.num_joints])
            centres, r = spheres[:, :3], spheres[:, 3, None]
            deltas = (centres[:, None, :] - self.positions[None, :, :]).reshape(-1, 3)
            sums = (r[:, None] + self.radii[None, :]).reshape(-1)
            table = centres[:, 2] - z_min - r.ravel()
            return jnp.concatenate([jnp.linalg.norm(deltas, axis=1) - sums, table])

        def alpha(self, h):
            return 10.0 * h

        def alpha_2(self, h_2):
            return 10.0 * h_2

    osc = PoseTaskTorqueController(
        n_joints=robot.num_joints, kp_task=np.array([50.0] * 3 + [20.0] * 3),
        kd_task=np.array([20.0] * 3 + [10.0] * 3), kp_joint=10.0, kd_joint=5.0,
        tau_min=None, tau_max=None)
    posture = jnp.array([0.0, -jnp.pi / 6, 0.0, -3 * jnp.pi / 4, 0.0, 5 * jnp.pi / 9, 0.0])

    def timed(fn, args):
        times, outs = [], []
        for a in args:
            t0 = time.perf_counter()
            out = jax.block_until_ready(fn(*a))
            times.append((time.perf_counter() - t0) * 1e6)
            outs.append(np.asarray(out).tolist())
        return times, outs

    z_all = [jnp.asarray(z) for z in states]
    u_all = [jnp.asarray(u) for u in u_nominal]
    t_all = [jnp.asarray(t) for t in targets]
    fns, rows = {}, {}
    for count in data["obstacles"]:
        cbf = CBF.from_config(Collisions(all_positions[:count], all_radii[:count]))
        rows[count] = len(robot.link_collision_data(jnp.zeros(robot.num_joints))) * (count + 1)

        def controller(z, z_ee_des, cbf=cbf):
            q, qdot = z[:robot.num_joints], z[robot.num_joints:]
            M, M_inv, g, c, J, ee = robot.torque_control_matrices(q, qdot)
            u = osc(q, qdot, pos=ee[:3, 3], rot=ee[:3, :3], des_pos=z_ee_des[:3],
                    des_rot=jnp.reshape(z_ee_des[3:12], (3, 3)), des_vel=z_ee_des[12:15],
                    des_omega=z_ee_des[15:18], des_accel=jnp.zeros(3),
                    des_alpha=jnp.zeros(3), des_q=posture,
                    des_qdot=jnp.zeros(robot.num_joints), J=J, M=M, M_inv=M_inv, g=g, c=c)
            return cbf.safety_filter(z, u)

        fns[("filter", count)] = (jax.jit(cbf.safety_filter), u_all)
        fns[("controller", count)] = (jax.jit(controller), t_all)
        for fn, second in fns[("filter", count)], fns[("controller", count)]:
            timed(fn, list(zip(z_all[:warmup], second[:warmup], strict=True)))  # compile, warm up
    print(json.dumps({"ready": True, "jax": jax.__version__, "cbfpy": _version("cbfpy"),
                      "rows": {str(k): v for k, v in rows.items()}}), flush=True)
    for line in sys.stdin:
        words = line.split()
        if not words or words[0] == "quit":
            break
        kind, count, start, stop = words[0], int(words[1]), int(words[2]), int(words[3])
        fn, second = fns[(kind, count)]
        times, outs = timed(fn, list(zip(z_all[start:stop], second[start:stop], strict=True)))
        print(json.dumps({"us": times, "u": outs}), flush=True)


def _version(name):
    from importlib.metadata import version

    return version(name)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
